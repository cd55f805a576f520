"""reference: the systems nobody here wrote, as judges of the tracer (DESIGN.md section 5).

    from reference import embree, mitsuba, compare
    ref_hits = embree.intersect(scene, origins, directions)        # Intel Embree 4, float32
    ref_img = mitsuba.render(scene, camera, 64, 48, spp=4)          # Mitsuba 3, Whitted
    compare.hits(scene.intersect(origins, directions), ref_hits, origins, directions)
    compare.images(tr.render(scene, camera, 64, 48, spp=4), ref_img)

Nothing heavy is imported here: embreex, mitsuba/drjit and colour-science are the
`reference` extra (pip install '.[reference]') and each module imports its own lazily,
raising `MissingReference` with the install command when it is absent.
"""


class MissingReference(ImportError):
    """A reference package (embreex, mitsuba, drjit, colour-science) is not installed."""

    def __init__(self, package: str, what: str):
        super().__init__(f"{what} needs the Python package {package!r}, which is not installed; "
                         f"install the reference extra: pip install '.[reference]'")
        self.package = package


__all__ = ["MissingReference"]
