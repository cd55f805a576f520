"""Image files: sRGB encoding values, PNG/EXR/npy round trips, and the files' bytes."""
import struct
import zlib

import numpy as np
import pytest

from tracer.imageio import (read_exr_header, read_image, read_png_srgb8, srgb_decode,
                            srgb_encode, to_srgb8, write_image)


@pytest.fixture
def image():
    """A small HDR image with values below 0, inside [0, 1] and above 1."""
    rng = np.random.default_rng(1234)
    img = rng.uniform(-0.1, 1.3, size=(5, 7, 3)).astype(np.float32)
    img[0, 0] = (0.0, 0.5, 1.0)
    return img


# ---- sRGB ---------------------------------------------------------------------------------
def test_srgb_encode_matches_the_standard_at_pinned_values():
    # IEC 61966-2-1: 12.92 x below 0.0031308, 1.055 x^(1/2.4) - 0.055 above; the values on the
    # right are worked out by hand from that formula, to 1e-9.
    linear = [0.0, 0.001, 0.0031308, 0.18, 0.5, 1.0]
    encoded = [0.0, 0.01292, 0.040449936, 0.461356129, 0.735356983, 1.0]
    np.testing.assert_allclose(srgb_encode(linear), encoded, rtol=0, atol=1e-9)


def test_srgb_decode_inverts_encode():
    x = np.linspace(0.0, 1.0, 1001)
    # Both branches are exact inverses; 1e-12 is float64 round-off of the power functions.
    np.testing.assert_allclose(srgb_decode(srgb_encode(x)), x, rtol=0, atol=1e-12)


def test_to_srgb8_clips_rounds_and_maps_nan_to_zero():
    linear = np.array([-1.0, 0.0, 0.18, 0.5, 0.21586, 1.0, 7.0, np.nan])
    # 0.18 -> 0.4614 * 255 = 117.65 -> 118; 0.5 -> 187.52 -> 188; 0.21586 is the linear value
    # of code 128 (0.50196); out-of-range values clip, NaN is written as 0.
    np.testing.assert_array_equal(to_srgb8(linear), [0, 0, 118, 188, 128, 255, 255, 0])


def test_to_srgb8_has_no_dithering():
    flat = np.full((8, 8, 3), 0.3, np.float32)
    assert np.unique(to_srgb8(flat)).tolist() == [149]   # 0.3 -> 0.5838 * 255 = 148.87


# ---- PNG ----------------------------------------------------------------------------------
def test_png_bytes_are_an_rgb8_file_of_the_srgb_codes(tmp_path, image):
    path = tmp_path / "a.png"
    write_image(path, image)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    length, kind = struct.unpack(">I4s", data[8:16])
    assert (length, kind) == (13, b"IHDR")
    w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", data[16:29])
    assert (w, h, depth, colour, interlace) == (7, 5, 8, 2, 0)
    # Decode the IDAT chunk by hand: filter byte 0, then the sRGB codes row by row.
    at = data.index(b"IDAT")
    (n,) = struct.unpack(">I", data[at - 4:at])
    rows = np.frombuffer(zlib.decompress(data[at + 4:at + 4 + n]), np.uint8).reshape(5, 1 + 21)
    np.testing.assert_array_equal(rows[:, 0], 0)
    np.testing.assert_array_equal(rows[:, 1:].reshape(5, 7, 3), to_srgb8(image))
    assert rows[0, 1:4].tolist() == [0, 188, 255]      # the pixel (0.0, 0.5, 1.0)
    assert data.endswith(b"IEND\xaeB`\x82")


def test_png_round_trip_is_within_half_an_srgb_step(tmp_path, image):
    path = tmp_path / "a.png"
    write_image(path, image)
    back = read_image(path)
    assert back.shape == image.shape and back.dtype == np.float32
    np.testing.assert_array_equal(read_png_srgb8(path), to_srgb8(image))
    # Re-encoding the decoded values gives the same codes (the decode is exact to float32).
    np.testing.assert_array_equal(to_srgb8(back), to_srgb8(image))
    # In sRGB space the error is at most half a code (1/510), plus float32 round-off.
    err = np.abs(srgb_encode(back) - srgb_encode(image))
    assert err.max() <= 0.5 / 255 + 1e-6


def test_png_is_read_by_mitsuba_and_mitsuba_png_is_read_back(tmp_path, image):
    mi = pytest.importorskip("mitsuba")
    path = tmp_path / "a.png"
    write_image(path, image)
    np.testing.assert_array_equal(np.array(mi.Bitmap(str(path))), to_srgb8(image))
    # Mitsuba's writer (libpng) uses the Sub, Up, Average and Paeth filters: read them back.
    codes = np.random.default_rng(5).integers(0, 256, size=(16, 13, 3), dtype=np.uint8)
    theirs = tmp_path / "theirs.png"
    mi.Bitmap(codes, mi.Bitmap.PixelFormat.RGB).write(str(theirs))
    np.testing.assert_array_equal(read_png_srgb8(theirs), codes)


# ---- OpenEXR ------------------------------------------------------------------------------
def test_exr_round_trip_is_exact(tmp_path, image):
    path = tmp_path / "a.exr"
    write_image(path, image)
    back = read_image(path)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, image)


def test_exr_magic_header_and_offset_table(tmp_path, image):
    path = tmp_path / "a.exr"
    write_image(path, image)
    data = path.read_bytes()
    assert data[:4] == b"\x76\x2f\x31\x01"             # magic number 20000630
    assert data[4:8] == b"\x02\x00\x00\x00"            # version 2, single-part scanline
    attrs, end = read_exr_header(data)
    assert list(attrs) == ["channels", "compression", "dataWindow", "displayWindow",
                           "lineOrder", "pixelAspectRatio", "screenWindowCenter",
                           "screenWindowWidth"]
    chlist = b"".join(c + b"\0" + struct.pack("<iB3xii", 2, 0, 1, 1) for c in (b"B", b"G", b"R"))
    assert attrs["channels"] == ("chlist", chlist + b"\0")          # FLOAT, B, G, R
    assert attrs["compression"] == ("compression", b"\x00")          # NO_COMPRESSION
    assert attrs["dataWindow"] == ("box2i", struct.pack("<iiii", 0, 0, 6, 4))
    assert attrs["displayWindow"] == attrs["dataWindow"]
    assert attrs["lineOrder"] == ("lineOrder", b"\x00")              # INCREASING_Y
    assert attrs["pixelAspectRatio"] == ("float", struct.pack("<f", 1.0))
    assert attrs["screenWindowCenter"] == ("v2f", struct.pack("<ff", 0.0, 0.0))
    assert attrs["screenWindowWidth"] == ("float", struct.pack("<f", 1.0))
    # One offset per scanline; each chunk: y, byte count, then B, G, R as float32.
    offsets = np.frombuffer(data, "<u8", count=5, offset=end)
    assert offsets[0] == end + 5 * 8
    for y, offset in enumerate(offsets):
        assert struct.unpack("<ii", data[offset:offset + 8]) == (y, 3 * 7 * 4)
        line = np.frombuffer(data, "<f4", count=21, offset=int(offset) + 8).reshape(3, 7)
        np.testing.assert_array_equal(line, image[y, :, ::-1].T)
    assert len(data) == offsets[-1] + 8 + 3 * 7 * 4


def test_exr_is_read_by_openexr(tmp_path, image):
    OpenEXR = pytest.importorskip("OpenEXR")
    path = tmp_path / "a.exr"
    write_image(path, image)
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        rgb = (channels["RGB"].pixels if "RGB" in channels else
               np.stack([channels[c].pixels for c in "RGB"], axis=2))
    assert rgb.dtype == np.float32
    np.testing.assert_array_equal(rgb, image)


def test_exr_is_read_by_mitsuba(tmp_path, image):
    mi = pytest.importorskip("mitsuba")
    path = tmp_path / "a.exr"
    write_image(path, image)
    np.testing.assert_array_equal(np.array(mi.Bitmap(str(path))), image)


def test_compressed_exr_is_refused_with_a_message(tmp_path, image):
    path = tmp_path / "a.exr"
    write_image(path, image)
    data = path.read_bytes().replace(b"compression\0compression\0\x01\0\0\0\x00",
                                     b"compression\0compression\0\x01\0\0\0\x03")
    path.write_bytes(data)
    with pytest.raises(ValueError, match="compression 3 is not supported"):
        read_image(path)


# ---- npy and errors -----------------------------------------------------------------------
def test_npy_is_float32_hwc(tmp_path, image):
    path = tmp_path / "a.npy"
    write_image(path, image.astype(np.float64))
    stored = np.load(path)
    assert stored.dtype == np.float32 and stored.shape == (5, 7, 3)
    np.testing.assert_array_equal(stored, image)
    np.testing.assert_array_equal(read_image(path), image)


def test_unknown_suffix_lists_the_valid_ones(tmp_path, image):
    with pytest.raises(ValueError, match=r"'\.tif'.*\.png.*\.exr.*\.npy"):
        write_image(tmp_path / "a.tif", image)
    with pytest.raises(ValueError, match=r"no suffix"):
        write_image(tmp_path / "a", image)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("shape", [(5, 7), (5, 7, 4), (0, 7, 3)])
def test_wrong_image_shape_is_a_value_error(tmp_path, shape):
    with pytest.raises(ValueError, match=r"shape \(H, W, 3\)"):
        write_image(tmp_path / "a.png", np.zeros(shape, np.float32))


def test_a_file_that_is_not_an_image_is_a_value_error(tmp_path):
    for name in ("a.png", "a.exr"):
        (tmp_path / name).write_bytes(b"not an image at all")
        with pytest.raises(ValueError, match="not a"):
            read_image(tmp_path / name)
