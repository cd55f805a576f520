"""Mesh files: OBJ, PLY and STL in, (vertices (V, 3) float64, faces (F, 3) int64) out.

    V, F = tracer.load_mesh("bunny.ply")
    scene.add_mesh(V, F)

- OBJ: `v x y z` and `f` lines (f i, i/t, i//n or i/t/n; 1-based, negative indices count back
  from the last vertex so far); polygons are fan-triangulated; a UTF-8 byte-order mark is
  skipped; other statements (vt, vn, g, o, s, usemtl, ...) are ignored.
- PLY: ascii, binary_little_endian or binary_big_endian; the `vertex` element's x, y, z and
  the `face` element's vertex_indices (or vertex_index) lists, fan-triangulated, and/or the
  `tristrips` element's strips (restart index -1, alternate triangles flipped to keep the
  winding; degenerate joining triangles dropped). Other elements and properties are read past.
  ASCII bodies are read in blocks of lines, so memory stays near the size of the arrays.
- OBJ and ASCII STL are decoded a block of lines at a time with numpy; a block with anything
  else (comments after data, tabs, relative indices, errors) goes to a line-by-line reader,
  which gives the same mesh or names the line of the error.
- STL: binary or ASCII; vertices shared between facets are merged.

Every file must be a regular file (symlinks are followed) of at most MESH_FILE_LIMIT bytes, and
a mesh must have at least one face. Every problem raises ValueError naming the file.
"""
from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MESH_FILE_LIMIT = 4 << 30      # bytes: 4 GiB, about 80 million binary PLY triangles
ASCII_BLOCK_LINES = 1 << 16    # lines of an ASCII PLY body decoded at a time


# ---- files --------------------------------------------------------------------------------
class FileProblem(ValueError):
    """A file that cannot be read as asked: "PATH: REASON"; `path` and `reason` apart."""

    def __init__(self, path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"{path}: {reason}")


def regular_file(path, what: str, limit: int) -> Path:
    """`path` with symlinks resolved, after checking that it is a regular file of at most
    `limit` bytes; FileProblem otherwise ("PATH: no such mesh file", "PATH: a directory, not a
    mesh file", ...). `what` names the file's role, e.g. "mesh file"."""
    path = Path(path)
    try:
        real = path.resolve(strict=True)
        info = real.stat()
    except FileNotFoundError:
        raise FileProblem(path, f"no such {what}") from None
    except (OSError, RuntimeError) as exc:       # a symlink loop, a permission problem
        raise FileProblem(path, f"cannot open the {what}: "
                                f"{getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        kind = "a directory" if stat.S_ISDIR(info.st_mode) else "a device or other special file"
        via = f" (a link to {real})" if real != path.absolute() else ""
        raise FileProblem(path, f"{kind}{via}, not a {what}")
    if info.st_size > limit:
        raise FileProblem(path, f"the {what} has {info.st_size} bytes, more than the limit of "
                                f"{_size(limit)}")
    return real


def read_limited(path, what: str, limit: int) -> bytes:
    """The bytes of a regular file (regular_file's checks), never more than `limit` of them
    (a file that grows while it is read is cut off with an error)."""
    real = regular_file(path, what, limit)
    try:
        with open(real, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise FileProblem(path, f"cannot read the {what}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise FileProblem(path, f"the {what} is larger than the limit of {_size(limit)}")
    return data


def _size(n: int) -> str:
    return f"{n >> 30} GiB" if n >= 1 << 30 else f"{n >> 20} MiB"


def load_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Load an OBJ, PLY or STL file (by its suffix): (vertices (V, 3) float64, faces (F, 3)
    int64 of 0-based vertex indices). ValueError for a file that is not a readable mesh with
    at least one face."""
    path = Path(path)
    loader = LOADERS.get(path.suffix.lower())
    if loader is None:
        raise ValueError(f"unknown mesh format {path.suffix or '(no suffix)'!r} of {str(path)!r}; "
                         f"valid: {', '.join(LOADERS)}")
    real = regular_file(path, "mesh file", MESH_FILE_LIMIT)
    try:
        vertices, faces = loader(real)
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        message = str(exc)
        if real != path and message.startswith(str(real)):   # name the file as the user did
            message = str(path) + message[len(str(real)):]
        raise ValueError(message) from None
    if len(faces) == 0:
        raise ValueError(f"{path}: the mesh has no faces ({len(vertices)} vertices); "
                         f"expected a {path.suffix.lower()} file with faces")
    return vertices, faces


# ---- polygons -----------------------------------------------------------------------------
def fan_triangulate(polygons) -> np.ndarray:
    """Triangles (F, 3) of polygons given as index sequences: (p0, pk, pk+1) for each k."""
    polygons = [np.asarray(p, dtype=np.int64) for p in polygons]
    sizes = np.array([len(p) for p in polygons], dtype=np.int64)
    flat = np.concatenate(polygons) if polygons else np.zeros(0, np.int64)
    return fan_triangulate_flat(flat, sizes)


def fan_triangulate_flat(flat: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Fan triangles of polygons stored one after another in `flat`, `sizes[i]` indices each
    (every size at least 3)."""
    if np.all(sizes == 3):
        return flat.reshape(-1, 3).astype(np.int64, copy=False)
    starts = np.cumsum(sizes) - sizes
    n_tri = sizes - 2
    first = np.repeat(starts, n_tri)
    k = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    return np.stack([flat[first], flat[first + k], flat[first + k + 1]], axis=1).astype(np.int64)


def strips_to_triangles(flat: np.ndarray) -> np.ndarray:
    """Triangles (F, 3) of triangle strips stored one after another in `flat`, separated by
    the restart index -1: strip s gives (s[i], s[i+1], s[i+2]) for even i and (s[i+1], s[i],
    s[i+2]) for odd i, so every triangle keeps the strip's winding. Triangles with a repeated
    vertex (the usual joins of strips) are dropped."""
    flat = np.append(np.asarray(flat, dtype=np.int64), -1)
    if len(flat) < 4:
        return np.zeros((0, 3), np.int64)
    a, b, c = flat[:-2], flat[1:-1], flat[2:]
    i = np.flatnonzero((a >= 0) & (b >= 0) & (c >= 0))
    restart = np.where(flat < 0, np.arange(len(flat)), -1)
    start = np.maximum.accumulate(restart)[i] + 1          # first index of i's strip
    odd = (i - start) % 2 == 1
    tri = np.stack([np.where(odd, b[i], a[i]), np.where(odd, a[i], b[i]), c[i]], axis=1)
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return tri[keep]


# ---- OBJ ----------------------------------------------------------------------------------
OBJ_BLOCK_CHARS = 1 << 22      # characters of OBJ text decoded at a time (about 4 MB)


def load_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Wavefront OBJ (see the module docstring). Returns (vertices (V, 3), faces (F, 3))."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if b"\0" in head:
        raise ValueError(f"{path}: not an OBJ file (binary data; OBJ is text with 'v' and 'f' "
                         f"lines)")
    mesh = _obj_by_blocks(path)
    return mesh if mesh is not None else _obj_by_lines(path)


def _obj_by_blocks(path):
    """The common case, `v x y z` and `f a b c ...` lines with positive indices (and /t/n
    references), decoded a block at a time with numpy. None when a block holds anything else
    (tabs, trailing comments, relative indices, bad numbers, `v` with w ...): then the line
    reader, which names the line of any error, reads the file."""
    vertices, flats, sizes = [], [], []
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        while True:
            lines = f.readlines(OBJ_BLOCK_CHARS)
            if not lines:
                break
            vl = [line[2:] for line in lines if line.startswith("v ")]
            fl = [line[2:] for line in lines if line.startswith("f ")]
            vtext, ftext = "".join(vl), "".join(fl)   # every line but a file's last ends in \n
            if "\t" in vtext + ftext or "#" in vtext + ftext or "-" in ftext:
                return None
            try:
                v = np.array(vtext.split(), dtype=np.float64)
                n = np.fromiter(map(len, map(str.split, fl)), np.int64, len(fl))
                refs = ftext.split()
                if "/" in ftext:                  # i/t, i//n, i/t/n: the vertex index i
                    refs = [ref.partition("/")[0] for ref in refs]
                flat = np.array(refs, dtype=np.int64)
            except (ValueError, OverflowError):
                return None
            if len(v) != 3 * len(vl) or not np.all(np.isfinite(v)) or np.any(n < 3) or \
                    np.any(flat < 1):
                return None
            vertices.append(v)
            flats.append(flat - 1)
            sizes.append(n)
    V = np.concatenate(vertices).reshape(-1, 3) if vertices else np.zeros((0, 3))
    flat = np.concatenate(flats) if flats else np.zeros(0, np.int64)
    if not len(flat) or flat.max() >= len(V):
        return None
    return V, fan_triangulate_flat(flat, np.concatenate(sizes))


def _obj_by_lines(path) -> tuple[np.ndarray, np.ndarray]:
    """load_obj, one line at a time, for whatever the block reader does not take."""
    vertices, polygons, face_lines = [], [], []
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            parts = line.split("#", 1)[0].split()
            if not parts:
                continue
            if parts[0] == "v":
                try:
                    vertices.append([float(x) for x in parts[1:4]])
                except ValueError:
                    vertices.append([])
                if len(vertices[-1]) != 3 or not all(map(math.isfinite, vertices[-1])):
                    raise ValueError(f"{path}:{lineno}: expected 'v x y z' with finite "
                                     f"numbers, got {line.strip()!r}")
            elif parts[0] == "f":
                polygon = []
                for token in parts[1:]:
                    try:
                        index = int(token.split("/")[0])
                    except ValueError:
                        raise ValueError(f"{path}:{lineno}: bad vertex reference {token!r} in "
                                         f"{line.strip()!r}") from None
                    if index == 0:
                        raise ValueError(f"{path}:{lineno}: vertex index 0 (OBJ indices start "
                                         f"at 1, or count back from -1)")
                    if index < 0:
                        index += len(vertices) + 1
                        if index < 1:
                            raise ValueError(f"{path}:{lineno}: relative index {token!r} "
                                             f"reaches before the first vertex")
                    polygon.append(index - 1)
                if len(polygon) < 3:
                    raise ValueError(f"{path}:{lineno}: a face needs at least 3 vertices, got "
                                     f"{line.strip()!r}")
                polygons.append(polygon)
                face_lines.append(lineno)
    for polygon, lineno in zip(polygons, face_lines):
        if max(polygon) >= len(vertices):
            raise ValueError(f"{path}:{lineno}: vertex index {max(polygon) + 1} out of range "
                             f"(the file has {len(vertices)} vertices)")
    if not polygons:
        what = f"{len(vertices)} vertices ('v' lines) but" if vertices else "no 'v' lines and"
        raise ValueError(f"{path}: not a mesh: {what} no faces ('f' lines)")
    return np.array(vertices, dtype=np.float64).reshape(-1, 3), fan_triangulate(polygons)


# ---- PLY ----------------------------------------------------------------------------------
PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
PLY_HEADER_LIMIT = 1 << 20     # bytes


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list   # (name, type) for scalars, (name, (count type, item type)) for lists

    def lists(self) -> list:
        return [name for name, t in self.properties if not isinstance(t, str)]


def _ply_header(f, path):
    """Read a PLY header from the open binary file f: (format, elements); f is left at the
    first byte of the body."""
    magic = f.readline(16)
    if magic.rstrip(b"\r\n") != b"ply":
        raise ValueError(f"{path}: not a PLY file (expected 'ply' ... 'end_header')")
    fmt, elements, size = None, [], len(magic)
    for lineno in range(2, 1 << 30):
        raw = f.readline(PLY_HEADER_LIMIT)
        size += len(raw)
        if not raw or size > PLY_HEADER_LIMIT:
            raise ValueError(f"{path}: not a PLY file (no 'end_header' in the first "
                             f"{_size(PLY_HEADER_LIMIT)})")
        words = raw.decode("latin-1").split()
        if words == ["end_header"]:
            break
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
                if fmt not in PLY_FORMATS:
                    raise ValueError(f"format {fmt!r} (valid: {', '.join(PLY_FORMATS)})")
            elif words[0] == "element":
                elements.append(PlyElement(words[1], int(words[2]), []))
                if elements[-1].count < 0:
                    raise ValueError("negative count")
            elif words[0] == "property" and words[1] == "list":
                elements[-1].properties.append(
                    (words[4], (PLY_TYPES[words[2]], PLY_TYPES[words[3]])))
            elif words[0] == "property":
                elements[-1].properties.append((words[2], PLY_TYPES[words[1]]))
            else:
                raise ValueError("unknown header line")
        except (IndexError, KeyError, ValueError) as exc:
            why = f" ({exc})" if isinstance(exc, ValueError) else ""
            raise ValueError(f"{path}: bad PLY header line {lineno}: "
                             f"{raw.decode('latin-1').strip()!r}{why}") from None
    if fmt is None:
        raise ValueError(f"{path}: PLY header has no format line")
    return fmt, elements


def _ply_read_binary(element: PlyElement, data, pos: int, endian: str):
    """One element of a binary PLY body: ({property: array}, next position). A list property
    becomes (flat values, sizes per row)."""
    def dt(t):
        return np.dtype(endian + t)
    if not element.lists():
        dtype = np.dtype([(name, dt(t)) for name, t in element.properties])
        if pos + dtype.itemsize * element.count > len(data):
            raise ValueError("file ends early")
        rows = np.frombuffer(data, dtype, count=element.count, offset=pos)
        return {name: rows[name] for name, _ in element.properties}, pos + rows.nbytes
    # Fast path: every list as long as the first row's, checked afterwards.
    if element.count:
        fields, at = [], pos
        for name, t in element.properties:
            if isinstance(t, str):
                fields.append((name, dt(t)))
                at += dt(t).itemsize
            elif at + dt(t[0]).itemsize > len(data):
                raise ValueError("file ends early")
            else:
                k = int(np.frombuffer(data, dt(t[0]), count=1, offset=at)[0])
                fields += [(name + "#count", dt(t[0])), (name, dt(t[1]), (k,))]
                at += dt(t[0]).itemsize + k * dt(t[1]).itemsize
        dtype = np.dtype(fields)
        if pos + dtype.itemsize * element.count <= len(data):
            rows = np.frombuffer(data, dtype, count=element.count, offset=pos)
            lists = element.lists()
            if all(np.all(rows[name + "#count"] == rows[name].shape[1]) for name in lists):
                return ({name: (rows[name].ravel(), np.full(element.count, rows[name].shape[1]))
                         if name in lists else rows[name] for name, _ in element.properties},
                        pos + rows.nbytes)
    # Mixed sizes: every row's size depends on its lists, so walk the rows once reading only
    # the counts, then gather every property with one vectorised index.
    layout = [(name, dt(t) if isinstance(t, str) else (dt(t[0]), dt(t[1])))
              for name, t in element.properties]
    n = element.count
    starts = np.empty(n, np.int64)
    sizes = {name: np.empty(n, np.int64) for name in element.lists()}
    fixed = sum(t.itemsize for _, t in layout if isinstance(t, np.dtype))
    first_name, first_type = layout[0]
    at = pos
    if list(sizes) == [first_name] and first_type[0] == np.dtype("u1"):
        # The usual `face`: one list with a uchar count first; walk bytes, not numpy scalars.
        step, counts = first_type[1].itemsize, sizes[first_name]
        for r in range(n):
            starts[r] = at
            k = data[at]
            counts[r] = k
            at += 1 + fixed + k * step
    else:
        for r in range(n):
            starts[r] = at
            for name, t in layout:
                if isinstance(t, np.dtype):
                    at += t.itemsize
                else:
                    k = int(np.frombuffer(data, t[0], count=1, offset=at)[0])
                    sizes[name][r] = k
                    at += t[0].itemsize + k * t[1].itemsize
    if at > len(data):
        raise ValueError("file ends early")
    raw = np.frombuffer(data, np.uint8)
    values, rel = {}, np.zeros(n, np.int64)     # rel: each row's offset so far
    for name, t in layout:
        if isinstance(t, np.dtype):
            idx = (starts + rel)[:, None] + np.arange(t.itemsize)
            values[name] = raw[idx].copy().view(t).ravel()
            rel += t.itemsize
        else:
            ct, it = t
            k = sizes[name]
            rel += ct.itemsize
            first = np.repeat(starts + rel, k)
            j = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
            idx = (first + j * it.itemsize)[:, None] + np.arange(it.itemsize)
            values[name] = (raw[idx].copy().view(it).ravel(), k)
            rel += k * it.itemsize
    return values, at


def _ply_read_ascii(element: PlyElement, f):
    """One element of an ASCII PLY body, one line per row, read from f in blocks of
    ASCII_BLOCK_LINES lines: {property: array}, a list property as (flat values, sizes).
    Scalars and list sizes fill arrays allocated once; the values of an integer list are
    kept as int64 block by block, so memory stays near the arrays' own size."""
    lists = element.lists()
    if len(lists) > 1:
        raise ValueError(f"element {element.name!r} has {len(lists)} list properties; "
                         f"at most one is supported in ASCII PLY")
    n, n_scalar = element.count, len(element.properties) - len(lists)
    values = {name: np.empty(n) for name, t in element.properties if isinstance(t, str)}
    before = next((p for p, (name, _) in enumerate(element.properties) if name in lists), None)
    if lists:
        item = np.dtype(dict(element.properties)[lists[0]][1])
        sizes, chunks = np.empty(n, np.int64), []
    row = 0
    while row < n:
        lines = [f.readline() for _ in range(min(n - row, ASCII_BLOCK_LINES))]
        if not lines[-1]:
            raise ValueError("file ends early")
        rows = slice(row, row + len(lines))
        row += len(lines)
        tokens = np.array(b" ".join(lines).split(), dtype=np.float64)
        if not lists:
            if tokens.size != n_scalar * len(lines):
                raise ValueError("a row has the wrong number of values")
            table = tokens.reshape(len(lines), n_scalar)
            for j, name in enumerate(values):
                values[name][rows] = table[:, j]
            continue
        width = np.fromiter((len(line.split()) for line in lines), np.int64, len(lines))
        starts = np.cumsum(width) - width
        k = width - n_scalar - 1
        if np.any(k < 0) or np.any(tokens[starts + before] != k):
            raise ValueError("a row's list size does not match its number of values")
        for p, (name, _) in enumerate(element.properties):
            if p == before:       # the list: its size at column `before`, then k values
                first = np.repeat(starts + before + 1, k)
                j = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
                chunk = tokens[first + j]
                if item.kind in "iu":
                    if np.any(chunk != np.round(chunk)):
                        raise ValueError(f"list {name!r} holds a non-integer value")
                    chunk = chunk.astype(np.int64)
                chunks.append(chunk)
                sizes[rows] = k
            else:                 # a scalar, shifted by the list's k values when after it
                values[name][rows] = tokens[starts + p + (k if p > before else 0)]
    if lists:
        values[lists[0]] = (np.concatenate(chunks) if chunks else np.zeros(0, np.int64), sizes)
    return values


def load_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Stanford PLY (see the module docstring). Returns (vertices (V, 3), faces (F, 3))."""
    with open(path, "rb") as f:
        fmt, elements = _ply_header(f, path)
        found = {}
        if fmt == "ascii":
            read = lambda element: _ply_read_ascii(element, f)                 # noqa: E731
        else:
            data = f.read()
            pos = 0

            def read(element):
                nonlocal pos
                values, pos = _ply_read_binary(element, data, pos, PLY_FORMATS[fmt])
                return values
        for element in elements:
            try:
                found[element.name] = read(element)
            except IndexError:
                raise ValueError(f"{path}: cannot read PLY element {element.name!r}: file ends "
                                 f"early") from None
            except ValueError as exc:
                raise ValueError(f"{path}: cannot read PLY element {element.name!r}: "
                                 f"{exc or 'file ends early'}") from None
    vertex = found.get("vertex")
    if vertex is None or not {"x", "y", "z"} <= set(vertex):
        raise ValueError(f"{path}: PLY file needs a 'vertex' element with x, y, z properties")
    vertices = np.stack([np.asarray(vertex[c], dtype=np.float64) for c in "xyz"], axis=1)
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"{path}: PLY vertices must be finite (found NaN or inf)")
    faces = [np.zeros((0, 3), np.int64)]
    for name in ("face", "tristrips"):
        element = found.get(name)
        if element is None:
            continue
        lists = element.get("vertex_indices", element.get("vertex_index"))
        if lists is None or not isinstance(lists, tuple):
            raise ValueError(f"{path}: PLY {name!r} element has no vertex_indices list")
        flat, sizes = lists
        low = 0 if name == "face" else -1                   # -1 restarts a strip
        if name == "tristrips":       # written as an unsigned int, -1 is 2^32 - 1
            flat = np.where(flat == 0xFFFFFFFF, -1.0, flat.astype(np.float64))
        bad = (flat < low) | (flat >= len(vertices))
        if flat.dtype.kind == "f":
            bad |= flat != np.round(flat)
        if np.any(bad):
            raise ValueError(f"{path}: PLY {name} vertex index {flat[bad][0]:g} out of range "
                             f"(the file has {len(vertices)} vertices)")
        flat = flat.astype(np.int64)
        if name == "face":
            small = np.flatnonzero(sizes < 3)
            if len(small):
                raise ValueError(f"{path}: PLY face {small[0]} has {sizes[small[0]]} vertices; "
                                 f"at least 3 needed")
            faces.append(fan_triangulate_flat(flat, sizes))
        else:                                               # strips end with their row too
            ends = np.cumsum(sizes)
            faces.append(strips_to_triangles(np.insert(flat, ends[:-1], -1)))
    return vertices, np.concatenate(faces)


# ---- STL ----------------------------------------------------------------------------------
def load_stl(path) -> tuple[np.ndarray, np.ndarray]:
    """STL, binary (80-byte header, uint32 count, 50 bytes a facet) or ASCII (`solid` ...
    `vertex x y z` ...): (vertices, faces) with equal vertices merged."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(84)
        n = int.from_bytes(head[80:84], "little") if len(head) == 84 else -1
        if size == 84 + 50 * n:       # binary (its header may start with "solid" too)
            facet = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            corners = np.fromfile(f, facet, count=n)["v"].reshape(-1, 3)
        elif head.lstrip().startswith(b"solid"):
            f.seek(0)
            corners = _stl_ascii_by_blocks(f)
            if corners is None:
                f.seek(0)
                corners = _stl_ascii_by_lines(f, path)
        else:
            raise ValueError(f"{path}: not an STL file (neither a binary STL of 84 + 50 n bytes "
                             f"nor ASCII text starting with 'solid')")
    corners = corners.astype(np.float64)
    if not np.all(np.isfinite(corners)):
        raise ValueError(f"{path}: STL vertices must be finite (found NaN or inf)")
    vertices, index = np.unique(corners, axis=0, return_inverse=True)
    return vertices, index.reshape(-1, 3).astype(np.int64)


def _stl_ascii_by_blocks(f):
    """The corners of an ASCII STL's `vertex x y z` lines, decoded a block at a time with numpy;
    None when a line does not fit (then the line reader names it)."""
    blocks = []
    while True:
        lines = f.readlines(OBJ_BLOCK_CHARS)
        if not lines:
            break
        words = b" ".join(line for line in lines if line.lstrip().startswith(b"vertex")).split()
        if len(words) % 4:
            return None
        words = np.array(words).reshape(-1, 4)
        if not np.all(words[:, 0] == b"vertex"):
            return None
        try:
            blocks.append(words[:, 1:].astype(np.float64))
        except ValueError:
            return None
    corners = np.concatenate(blocks) if blocks else np.zeros((0, 3))
    return corners if len(corners) % 3 == 0 else None


def _stl_ascii_by_lines(f, path) -> np.ndarray:
    """The corners of an ASCII STL, one line at a time, naming the line of any error."""
    coords = []
    for lineno, line in enumerate(f, 1):
        words = line.split()
        if words and words[0] == b"vertex":
            try:
                coords.append([float(x) for x in words[1:4]])
            except ValueError:
                coords.append([])
            if len(coords[-1]) != 3:
                raise ValueError(f"{path}:{lineno}: expected 'vertex x y z', got "
                                 f"{line.decode('latin-1').strip()!r}")
    if len(coords) % 3:
        raise ValueError(f"{path}: ASCII STL has {len(coords)} vertices, not 3 a facet")
    return np.array(coords, dtype=np.float64).reshape(-1, 3)


LOADERS = {".obj": load_obj, ".ply": load_ply, ".stl": load_stl}
