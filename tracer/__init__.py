"""tracer: a Whitted ray tracer with a C core, the 1989 paper's acceleration schemes
(quadrants, octree) and modern ones (grid, BVH), validated against Embree and Mitsuba 3.

    import tracer as tr
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0, material=tr.Diffuse((0.8, 0.2, 0.2)))
    scene.add_point_light((2, 3, 4), intensity=(20, 20, 20))
    image = tr.render(scene, tr.Camera((0, 0, 5), (0, 0, 0), (0, 1, 0), 40), 320, 240)
"""
from .camera import Camera
from .imageio import read_image, write_image
from .materials import Diffuse, Glass, Mirror
from .meshio import load_mesh
from .plan import plan
from .render import render
from .registry import Tree, get_include, load_plugins, register_accelerator
from .scene import Hits, Scene, accelerator_params, accelerators

__all__ = ["Camera", "Diffuse", "Glass", "Mirror", "Scene", "Hits", "render", "plan",
           "accelerators", "accelerator_params", "load_mesh", "read_image", "write_image",
           "register_accelerator", "Tree", "get_include"]
__version__ = "0.1.0"

load_plugins()   # the entry-point group tracer.accelerators (tracer/registry.py)
