"""Image files for the tracer's (H, W, 3) linear-RGB radiance images, with numpy alone.

    write_image("out.png", image)   # 8-bit sRGB-encoded PNG (what a person looks at)
    write_image("out.exr", image)   # OpenEXR, float32 RGB, no compression (linear radiance)
    write_image("out.npy", image)   # numpy float32 array (linear radiance)
    image = read_image("out.exr")   # (H, W, 3) float32, linear

PNG: linear values are clipped to [0, 1], NaN is written as 0, then encoded with the exact sRGB
transfer function (IEC 61966-2-1) and rounded to the nearest of 256 levels (halves up), with no
dithering. read_image decodes a PNG back to linear values, so a round trip is exact to within
half an 8-bit sRGB step.

EXR: a single-part scanline file as the OpenEXR file layout specifies it: magic and version,
a header (channels, compression, dataWindow, displayWindow, lineOrder, pixelAspectRatio,
screenWindowCenter, screenWindowWidth), an offset table of one entry per scanline, then one
chunk per scanline holding the B, G and R channels (alphabetical, as the format requires) as
little-endian float32. read_image reads uncompressed scanline files with FLOAT or HALF
channels, which covers what write_image writes; compressed files are refused with a message.
"""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

FORMATS = {
    ".png": "8-bit sRGB-encoded PNG",
    ".exr": "OpenEXR float32 RGB, linear",
    ".npy": "numpy float32 (H, W, 3), linear",
}


def image_format(path) -> str:
    """The suffix of `path` (lower case) if it names a format write_image knows; else ValueError."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        valid = ", ".join(f"{s} ({d})" for s, d in FORMATS.items())
        raise ValueError(f"unknown image format {suffix or '(no suffix)'!r} for {str(path)!r}; "
                         f"valid: {valid}")
    return suffix


def write_image(path, image) -> None:
    """Write an (H, W, 3) linear-RGB image; the format follows the suffix (.png, .exr, .npy)."""
    suffix = image_format(path)
    rgb = _rgb_image(image)
    if suffix == ".png":
        write_png(path, rgb)
    elif suffix == ".exr":
        write_exr(path, rgb)
    else:
        np.save(path, rgb)


def read_image(path) -> np.ndarray:
    """Read an image as (H, W, 3) float32 linear RGB (PNGs are decoded from sRGB)."""
    suffix = image_format(path)
    if suffix == ".png":
        return read_png(path)
    if suffix == ".exr":
        return read_exr(path)
    return _rgb_image(np.load(path))


def _rgb_image(image) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"image must have shape (H, W, 3) with H, W >= 1, got {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"image must be numeric, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.float32)


# ---- sRGB ---------------------------------------------------------------------------------
def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function (OETF) of linear values in [0, 1] (clipped; NaN -> 0)."""
    x = np.clip(np.nan_to_num(np.asarray(linear, dtype=np.float64), nan=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded) -> np.ndarray:
    """Inverse of srgb_encode on [0, 1]."""
    y = np.asarray(encoded, dtype=np.float64)
    return np.where(y <= 0.04045, y / 12.92, np.power((y + 0.055) / 1.055, 2.4))


def to_srgb8(image) -> np.ndarray:
    """(H, W, 3) uint8: sRGB-encoded and rounded to the nearest level (halves up)."""
    return np.floor(srgb_encode(image) * 255.0 + 0.5).astype(np.uint8)


# ---- PNG ----------------------------------------------------------------------------------
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def write_png(path, image) -> None:
    """8-bit RGB PNG of a linear image (sRGB-encoded), filter type 0 on every row."""
    pixels = to_srgb8(_rgb_image(image))
    h, w, _ = pixels.shape
    # Each scanline is preceded by its filter type byte (0 = None).
    rows = np.concatenate([np.zeros((h, 1), np.uint8), pixels.reshape(h, w * 3)], axis=1)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8 bits, truecolour, no interlace
    with open(path, "wb") as f:
        f.write(PNG_SIGNATURE)
        f.write(_png_chunk(b"IHDR", ihdr))
        f.write(_png_chunk(b"IDAT", zlib.compress(rows.tobytes(), 6)))
        f.write(_png_chunk(b"IEND", b""))


def read_png_srgb8(path) -> np.ndarray:
    """The stored 8-bit values of a PNG as (H, W, 3) uint8. Reads non-interlaced 8-bit
    greyscale, RGB and RGBA files (alpha dropped) with any of the five filter types."""
    data = Path(path).read_bytes()
    if data[:8] != PNG_SIGNATURE:
        raise ValueError(f"{path}: not a PNG file (bad signature)")
    pos, header, idat = 8, None, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        if zlib.crc32(kind + body) & 0xFFFFFFFF != crc:
            raise ValueError(f"{path}: CRC mismatch in {kind.decode('latin-1')} chunk")
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if header is None:
        raise ValueError(f"{path}: PNG without IHDR chunk")
    w, h, depth, colour, _, _, interlace = header
    channels = {0: 1, 2: 3, 6: 4}.get(colour)
    if depth != 8 or channels is None or interlace != 0:
        raise ValueError(f"{path}: only 8-bit non-interlaced grey, RGB or RGBA PNGs are read "
                         f"(got bit depth {depth}, colour type {colour}, interlace {interlace})")
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8)
    stride = w * channels
    if raw.size != h * (stride + 1):
        raise ValueError(f"{path}: image data has {raw.size} bytes, expected {h * (stride + 1)}")
    raw = raw.reshape(h, stride + 1)
    out = np.zeros((h, w, channels), np.uint8)
    prev = np.zeros((w, channels), np.int32)
    for y in range(h):
        out[y] = prev = _unfilter_row(raw[y, 0], raw[y, 1:].reshape(w, channels).astype(np.int32),
                                      prev, path)
    if channels == 1:
        return np.repeat(out, 3, axis=2)
    return np.ascontiguousarray(out[:, :, :3])


def _unfilter_row(kind, row, prev, path):
    """Undo one scanline's PNG filter; row and prev are (W, channels) int32."""
    if kind == 0:
        return row
    if kind == 1:  # Sub: running sum along the row
        return np.cumsum(row, axis=0) % 256
    if kind == 2:  # Up
        return (row + prev) % 256
    if kind not in (3, 4):
        raise ValueError(f"{path}: unknown PNG filter type {kind}")
    out = np.zeros_like(row)
    left = np.zeros(row.shape[1], np.int32)
    upper_left = np.zeros(row.shape[1], np.int32)
    for x in range(row.shape[0]):
        up = prev[x]
        if kind == 3:  # Average
            predictor = (left + up) // 2
        else:  # Paeth
            p = left + up - upper_left
            pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - upper_left)
            predictor = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, upper_left))
        out[x] = left = (row[x] + predictor) % 256
        upper_left = up
    return out


def read_png(path) -> np.ndarray:
    """A PNG decoded back to linear RGB, (H, W, 3) float32."""
    return srgb_decode(read_png_srgb8(path) / 255.0).astype(np.float32)


# ---- OpenEXR ------------------------------------------------------------------------------
EXR_MAGIC = 20000630                  # bytes 76 2f 31 01
EXR_VERSION = 2                       # single-part scanline file, no flags
EXR_PIXEL_TYPES = {1: np.dtype("<f2"), 2: np.dtype("<f4")}   # HALF, FLOAT (0 = UINT)
EXR_FLOAT = 2
EXR_NO_COMPRESSION = 0


def _exr_attribute(name: str, kind: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


def write_exr(path, image) -> None:
    """OpenEXR scanline file: FLOAT channels B, G, R, NO_COMPRESSION, one scanline per chunk."""
    rgb = _rgb_image(image)
    h, w, _ = rgb.shape
    names = ("B", "G", "R")
    # chlist: name, pixel type, pLinear, 3 reserved bytes, x and y sampling; then a 0 byte.
    chlist = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", EXR_FLOAT, 0, 1, 1)
                      for n in names) + b"\0"
    window = struct.pack("<iiii", 0, 0, w - 1, h - 1)
    header = b"".join([
        struct.pack("<ii", EXR_MAGIC, EXR_VERSION),
        _exr_attribute("channels", "chlist", chlist),
        _exr_attribute("compression", "compression", bytes([EXR_NO_COMPRESSION])),
        _exr_attribute("dataWindow", "box2i", window),
        _exr_attribute("displayWindow", "box2i", window),
        _exr_attribute("lineOrder", "lineOrder", bytes([0])),   # INCREASING_Y
        _exr_attribute("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
        _exr_attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
        _exr_attribute("screenWindowWidth", "float", struct.pack("<f", 1.0)),
        b"\0",
    ])
    # Each chunk: scanline y, byte count, then the channels one after another.
    planar = np.ascontiguousarray(rgb[:, :, ::-1].transpose(0, 2, 1), dtype="<f4")  # (H, BGR, W)
    line_bytes = 3 * w * 4
    chunk_bytes = 8 + line_bytes
    table_end = len(header) + 8 * h
    offsets = np.arange(h, dtype="<u8") * chunk_bytes + table_end
    with open(path, "wb") as f:
        f.write(header)
        f.write(offsets.tobytes())
        for y in range(h):
            f.write(struct.pack("<ii", y, line_bytes))
            f.write(planar[y].tobytes())


def read_exr_header(data: bytes, path="<bytes>") -> tuple[dict, int]:
    """Parse an OpenEXR header: ({name: (type, raw value bytes)}, offset after the header)."""
    if len(data) < 8:
        raise ValueError(f"{path}: not an OpenEXR file (too short)")
    magic, version = struct.unpack("<ii", data[:8])
    if magic != EXR_MAGIC:
        raise ValueError(f"{path}: not an OpenEXR file (bad magic number)")
    # Low byte: format version 2; flag bits: 0x200 tiled, 0x800 deep, 0x1000 multi-part
    # (0x400, long attribute names, does not change the layout).
    if version & 0xFF != 2 or version & (0x200 | 0x800 | 0x1000):
        raise ValueError(f"{path}: only single-part scanline OpenEXR files are read "
                         f"(version field {version:#x})")
    attrs, pos = {}, 8
    while True:
        end = data.index(b"\0", pos)
        name = data[pos:end].decode()
        pos = end + 1
        if not name:
            return attrs, pos
        end = data.index(b"\0", pos)
        kind = data[pos:end].decode()
        (size,) = struct.unpack("<i", data[end + 1:end + 5])
        attrs[name] = (kind, data[end + 5:end + 5 + size])
        pos = end + 5 + size


def _exr_channels(raw: bytes) -> list[tuple[str, int]]:
    channels, pos = [], 0
    while raw[pos] != 0:
        end = raw.index(b"\0", pos)
        name = raw[pos:end].decode()
        pixel_type, _, xs, ys = struct.unpack("<iB3xii", raw[end + 1:end + 17])
        if (xs, ys) != (1, 1):
            raise ValueError(f"channel {name!r} is subsampled ({xs}, {ys}); not supported")
        channels.append((name, pixel_type))
        pos = end + 17
    return channels


def read_exr(path) -> np.ndarray:
    """Read an uncompressed scanline OpenEXR file's R, G, B channels as (H, W, 3) float32."""
    data = Path(path).read_bytes()
    attrs, pos = read_exr_header(data, path)
    for required in ("channels", "compression", "dataWindow"):
        if required not in attrs:
            raise ValueError(f"{path}: OpenEXR header lacks the {required!r} attribute")
    compression = attrs["compression"][1][0]
    if compression != EXR_NO_COMPRESSION:
        raise ValueError(f"{path}: OpenEXR compression {compression} is not supported "
                         f"(only NO_COMPRESSION, as write_exr writes)")
    channels = _exr_channels(attrs["channels"][1])
    names = [name for name, _ in channels]
    if not {"R", "G", "B"} <= set(names):
        raise ValueError(f"{path}: OpenEXR file needs R, G and B channels, has {names}")
    for name, pixel_type in channels:
        if pixel_type not in EXR_PIXEL_TYPES:
            raise ValueError(f"{path}: channel {name!r} has pixel type {pixel_type}; "
                             f"only HALF (1) and FLOAT (2) are read")
    x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"][1])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    offsets = np.frombuffer(data, "<u8", count=h, offset=pos)
    planes = {name: np.zeros((h, w), np.float32) for name in names}
    for offset in offsets:
        y, size = struct.unpack("<ii", data[offset:offset + 8])
        at = int(offset) + 8
        for name, pixel_type in channels:
            dtype = EXR_PIXEL_TYPES[pixel_type]
            planes[name][y - y0] = np.frombuffer(data, dtype, count=w, offset=at)
            at += w * dtype.itemsize
        if at != offset + 8 + size:
            raise ValueError(f"{path}: scanline {y} holds {size} bytes, channels need "
                             f"{at - offset - 8}")
    return np.stack([planes["R"], planes["G"], planes["B"]], axis=2)
