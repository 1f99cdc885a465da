import numpy as np
import pytest
from PIL import Image

from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.mapio import load_map, read_metadata, save_map
from omnizen.stack.runtime.errors import ConfigError


def _trinary_grid() -> GridMap:
    rng = np.random.default_rng(0)
    data = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(37, 53))
    return GridMap(data, 0.05, origin=(-1.25, 3.5, 0.1))


@pytest.mark.parametrize("fmt", ["pgm", "png"])
def test_trinary_round_trip_is_exact(tmp_path, fmt):
    grid = _trinary_grid()
    yaml_file, image_file = save_map(grid, tmp_path / "room", image_format=fmt)
    assert yaml_file.name == "room.yaml" and image_file.name == f"room.{fmt}"
    back = load_map(yaml_file)
    assert np.array_equal(back.data, grid.data)
    assert back.resolution == grid.resolution
    assert back.origin == pytest.approx(grid.origin)


def test_saved_files_are_map_saver_format(tmp_path):
    grid = GridMap(np.array([[0, 100], [-1, 0]], dtype=np.int8), 0.1, origin=(1.0, 2.0, 0.0))
    yaml_file, image_file = save_map(grid, tmp_path / "m.yaml")
    with Image.open(image_file) as img:
        assert img.format == "PPM" and img.mode == "L"  # PGM (P5), 8-bit grey
        pixels = np.asarray(img)
    # image row 0 is the top = GridMap's last row; free 254, occupied 0, unknown 205
    assert pixels.tolist() == [[205, 254], [254, 0]]
    meta = read_metadata(yaml_file)
    assert meta.image == image_file and meta.mode == "trinary" and not meta.negate
    assert meta.origin == (1.0, 2.0, 0.0) and meta.resolution == 0.1
    assert meta.occupied_thresh == 0.65 and meta.free_thresh == 0.196


def test_reads_a_ros1_style_map_with_negate_and_scale(tmp_path):
    # 4 pixels: black, white, ROS "unknown" grey 205, and a mid grey
    Image.fromarray(np.array([[0, 255, 205, 128]], dtype=np.uint8)).save(tmp_path / "a.pgm")
    (tmp_path / "a.yaml").write_text(
        "image: a.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n"
    )
    assert load_map(tmp_path / "a.yaml").data.tolist() == [[100, 0, -1, -1]]
    (tmp_path / "b.yaml").write_text(
        "image: a.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 1\n"
    )
    assert load_map(tmp_path / "b.yaml").data.tolist() == [[0, 100, 100, -1]]
    (tmp_path / "c.yaml").write_text(
        "image: a.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nmode: scale\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n"
    )
    # p(128) = 127/255 = 0.498 -> 99 * (0.498 - 0.196) / (0.65 - 0.196) = 66
    assert load_map(tmp_path / "c.yaml").data.tolist() == [[100, 0, 0, 66]]


def test_colour_image_channels_are_averaged(tmp_path):
    rgb = np.zeros((1, 2, 3), dtype=np.uint8)
    rgb[0, 1] = (255, 255, 0)  # average 170 -> p = 0.333: unknown
    Image.fromarray(rgb).save(tmp_path / "c.png")
    (tmp_path / "c.yaml").write_text(
        "image: c.png\nresolution: 1\norigin: [0, 0, 0]\noccupied_thresh: 0.65\n"
        "free_thresh: 0.196\nnegate: 0\n"
    )
    assert load_map(tmp_path / "c.yaml").data.tolist() == [[100, -1]]


@pytest.mark.parametrize(
    "text, what",
    [
        (
            "resolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
            "image",
        ),
        (
            "image: x.pgm\nresolution: -1\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
            "resolution",
        ),
        (
            "image: x.pgm\nresolution: 0.05\norigin: [0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
            "origin",
        ),
        (
            "image: x.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\nmode: fancy\n",
            "mode",
        ),
    ],
)
def test_bad_yaml_is_a_config_error_naming_the_key(tmp_path, text, what):
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(ConfigError, match=what):
        read_metadata(tmp_path / "bad.yaml")


def test_missing_image_is_a_config_error(tmp_path):
    (tmp_path / "m.yaml").write_text(
        "image: nope.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n"
    )
    with pytest.raises(ConfigError, match="nope.pgm"):
        load_map(tmp_path / "m.yaml")
