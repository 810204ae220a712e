"""Hostile input files through the CLI: huge-header photos and STL files that lie about their size (issue 12)."""

import struct
import zlib

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from bendlab.cli import app
from design.meshio import MeshError, load_mesh
from vision import ImageTooLargeError, read_image
from vision.image import write_image

runner = CliRunner()


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


@pytest.fixture(scope="module")
def huge_png(tmp_path_factory):
    """A valid 20000 x 20000 grey PNG of zeros (~1.7 MB), written row by row so the test never holds it."""
    path = tmp_path_factory.mktemp("huge") / "huge.png"
    width = height = 20000
    z = zlib.compressobj(1)
    row = bytes(width + 1)  # filter byte + one row of zeros
    idat = b"".join([z.compress(row) for _ in range(height)] + [z.flush()])
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b""))
    assert path.stat().st_size < 3_000_000
    return path


@pytest.fixture
def no_decoding(monkeypatch):
    """Decoding the huge photo would take 400 MB and measuring it 10 GB: fail at once instead."""

    def refuse(*args, **kwargs):
        raise AssertionError("the photo was decoded: its header was not checked first")

    monkeypatch.setattr(cv2, "imdecode", refuse)


def test_measure_refuses_a_huge_header_before_decoding(huge_png, no_decoding):
    r = runner.invoke(app, ["measure", str(huge_png), "--mm-per-px", "0.1"])
    assert r.exit_code == 2, r.output
    out = " ".join(r.output.split())  # the error may wrap
    assert str(huge_png) in out and "20000 x 20000 px" in out and "limit of 50 megapixels" in out


def test_the_limit_is_an_option(huge_png, no_decoding):
    r = runner.invoke(app, ["measure", str(huge_png), "--mm-per-px", "0.1", "--max-megapixels", "10"])
    assert r.exit_code == 2 and "limit of 10 megapixels" in r.output
    r = runner.invoke(app, ["measure", str(huge_png), "--mm-per-px", "0.1", "--max-megapixels", "-1"])
    assert r.exit_code == 2 and "--max-megapixels -1" in r.output
    r = runner.invoke(app, ["camera", "calibrate", str(huge_png), "--out", "cal.json"])
    assert r.exit_code == 2 and "20000 x 20000 px" in " ".join(r.output.split())


def test_a_file_camera_and_a_background_keep_the_limit_of_the_rig_config(huge_png, no_decoding, tmp_path):
    from confkit import ConfigError
    from bendlab.campaign import PhotoMeasurer
    from rig.camera import CameraConfig, CameraConfigError, open_camera
    from vision.image import DEFAULT_MAX_MEGAPIXELS

    assert CameraConfig(kind="file").max_megapixels == DEFAULT_MAX_MEGAPIXELS  # one default, stated twice
    with pytest.raises(CameraConfigError, match=r"20000 x 20000 px.*camera.max_megapixels"):
        open_camera(CameraConfig(kind="file", path=str(huge_png)))
    with pytest.raises(ConfigError, match=r"camera.background.*limit of 10 megapixels"):
        PhotoMeasurer.from_config(CameraConfig(kind="file", background=str(huge_png), max_megapixels=10))


def test_read_image_limit_for_formats_other_than_png(tmp_path):
    photo = tmp_path / "photo.tif"
    write_image(photo, np.zeros((1000, 1200), np.uint16))
    with pytest.raises(ImageTooLargeError, match=r"1200 x 1000 px \(1.2 megapixels.*limit of 1 megapixels"):
        read_image(photo, max_megapixels=1)
    assert read_image(photo, max_megapixels=2).shape == (1000, 1200)
    assert read_image(photo, max_megapixels=None).dtype == np.uint16


def _tetra_stl(path, count=None, header=b"binary tetrahedron"):
    corners = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], np.float32)
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    body = b"".join(struct.pack("<3f", 0, 0, 0) + corners[list(f)].tobytes() + b"\0\0" for f in faces)
    path.write_bytes(header.ljust(80, b" ") + struct.pack("<I", len(faces) if count is None else count) + body)
    return path


def _hollow(path, tmp_path, *extra):
    return runner.invoke(app, ["hollow", str(path), "--thickness", "1", "--out", str(tmp_path / "out.stl"),
                               "--grid", "32", *extra])


def test_hollow_refuses_an_stl_claiming_a_billion_triangles(tmp_path):
    r = _hollow(_tetra_stl(tmp_path / "liar.stl", 10**9), tmp_path)
    assert r.exit_code == 2
    out = " ".join(r.output.split())
    assert "liar.stl" in out and "claims 1000000000 triangles" in out and "hold at most 4" in out
    assert "ModuleNotFoundError" not in out and "charset" not in out


def test_a_header_count_below_the_body_is_read_by_the_size_with_a_warning(tmp_path, caplog):
    path = _tetra_stl(tmp_path / "zero.stl", 0)
    mesh, report = load_mesh(path)
    assert len(mesh.faces) == 4 and mesh.is_watertight
    assert "says 0 triangles but the file holds 4" in report["warnings"][0]
    assert "says 0 triangles" in caplog.text
    r = _hollow(path, tmp_path)
    assert r.exit_code == 0, r.output


def test_a_header_count_above_the_body_is_refused_as_truncated(tmp_path):
    r = _hollow(_tetra_stl(tmp_path / "five.stl", 5), tmp_path)
    assert r.exit_code == 2 and "claims 5 triangles" in r.output and "hold at most 4" in r.output
    assert "no triangles" not in r.output


def test_a_binary_stl_whose_header_starts_with_solid_is_still_binary(tmp_path):
    mesh, _ = load_mesh(_tetra_stl(tmp_path / "solid.stl", header=b"solid exported by some CAD"))
    assert len(mesh.faces) == 4


def test_a_body_of_partial_triangles_is_refused(tmp_path):
    path = _tetra_stl(tmp_path / "ragged.stl")
    path.write_bytes(path.read_bytes() + b"\0" * 7)
    with pytest.raises(MeshError, match="not a whole number of 50-byte triangles"):
        load_mesh(path)


def test_max_triangles_bounds_every_format(tmp_path):
    with pytest.raises(MeshError, match="4 triangles, more than the 3 accepted"):
        load_mesh(_tetra_stl(tmp_path / "t.stl"), max_triangles=3)
    r = _hollow(_tetra_stl(tmp_path / "t.stl"), tmp_path, "--max-triangles", "3")
    assert r.exit_code == 2 and "more than the 3 accepted" in r.output
    obj = tmp_path / "t.obj"
    obj.write_text("v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    with pytest.raises(MeshError, match="more than the 3 accepted"):
        load_mesh(obj, max_triangles=3)
    big = tmp_path / "big.obj"
    big.write_text("# padding\n" * 200)
    with pytest.raises(MeshError, match="more than a OBJ file of 1 triangles"):
        load_mesh(big, max_triangles=1)


def test_an_ascii_stl_with_binary_bytes_is_refused_clearly(tmp_path):
    path = tmp_path / "odd.stl"
    path.write_bytes(b"solid odd\n" + b"facet normal 0 0 1\n" * 3 + b"\xff\xfe\x80 endsolid\n")
    with pytest.raises(MeshError, match="not text"):
        load_mesh(path)
