"""flockzoo.render: frames, the human viewer, GIF/MP4 writing."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon, box

from flockzoo import render
from flockzoo.render import MARGIN, HumanViewer, heading_colors, render_frame, save_gif, save_mp4


@dataclass(frozen=True)
class StandInScenario:
    """The slice of ``flockzoo.geometry.Scenario`` that rendering reads."""

    arena: Polygon
    obstacles: tuple[Polygon, ...]
    path: LineString
    spawn_region: Polygon
    goal_radius: float

    @property
    def goal(self) -> np.ndarray:
        return np.asarray(self.path.coords[-1], dtype=np.float64)

    @property
    def goal_region(self) -> Polygon:
        return Point(self.goal).buffer(self.goal_radius)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return self.arena.bounds


def make_scenario(width: float = 20.0, height: float = 10.0) -> StandInScenario:
    return StandInScenario(
        arena=box(0, 0, width, height),
        obstacles=(box(0.45 * width, 0.3 * height, 0.55 * width, 0.6 * height),),
        path=LineString([(1, 1), (0.5 * width, 0.8 * height), (width - 2, height - 2)]),
        spawn_region=box(0.5, 0.5, 3, 3),
        goal_radius=1.0,
    )


def expected_pixel(scenario: StandInScenario, size: int, x: float, y: float) -> tuple[int, int]:
    """(row, col) of a world point, from the documented layout: MARGIN border, y up."""
    minx, miny, maxx, maxy = scenario.bounds
    span = max(maxx - minx, maxy - miny)
    pad = MARGIN * span
    scale = size / (span + 2 * pad)
    return int((maxy + pad - y) * scale), int((x - minx + pad) * scale)


def test_shape_dtype_and_aspect() -> None:
    wide = render_frame(make_scenario(20, 10), np.zeros((0, 3)), 0.1, size=200)
    assert wide.dtype == np.uint8
    assert wide.ndim == 3 and wide.shape[2] == 3
    assert wide.shape[1] == 200
    assert wide.shape[0] == pytest.approx(200 * (10 + 1.2) / (20 + 1.2), abs=1)
    tall = render_frame(make_scenario(5, 15), np.zeros((0, 3)), 0.1, size=150)
    assert tall.shape[0] == 150
    assert tall.shape[1] == pytest.approx(150 * (5 + 0.9) / (15 + 0.9), abs=1)


def test_background_layers() -> None:
    sc = make_scenario()
    img = render_frame(sc, np.zeros((0, 3)), 0.1, size=400)
    assert tuple(img[0, 0]) == render._OUTSIDE  # margin is outside the arena
    r, c = expected_pixel(sc, 400, 15.0, 2.0)
    assert tuple(img[r, c]) == render._FREE
    r, c = expected_pixel(sc, 400, 10.0, 4.5)  # obstacle centre
    assert tuple(img[r, c]) == render._OBSTACLE
    r, c = expected_pixel(sc, 400, 18.0, 7.4)  # goal disc, off the path: green over white
    g = img[r, c].astype(int)
    assert g[1] > g[0] and g[1] > g[2] and tuple(g) != render._FREE


def test_robot_drawn_in_its_heading_colour_with_y_up() -> None:
    sc = make_scenario()
    size = 400
    x, y, theta = 3.0, 8.0, 0.0  # upper-left of the arena, heading +x
    img = render_frame(sc, np.array([[x, y, theta]]), robot_radius=0.5, size=size)
    colour = tuple(heading_colors(np.array([theta]))[0])
    r, c = expected_pixel(sc, size, x - 0.25, y)  # behind the centre: off the heading tick
    assert tuple(img[r, c]) == colour
    mirrored_r, _ = expected_pixel(sc, size, x - 0.25, 10.0 - y)
    assert tuple(img[mirrored_r, c]) != colour
    assert r < img.shape[0] / 2  # world up is image up
    # the heading tick is dark and points along +x
    r_tip, c_tip = expected_pixel(sc, size, x + 0.35, y)
    assert img[r_tip, c_tip].astype(int).sum() < 3 * 80


def test_heading_colours_differ_and_wrap() -> None:
    cols = heading_colors(np.array([0.0, np.pi / 2, np.pi, 2 * np.pi, -np.pi]))
    assert cols.shape == (5, 3) and cols.dtype == np.uint8
    assert tuple(cols[0]) == tuple(cols[3])  # 0 and 2 pi
    assert tuple(cols[2]) == tuple(cols[4])  # pi and -pi
    assert len({tuple(c) for c in cols[:3]}) == 3


def test_different_poses_give_different_frames() -> None:
    sc = make_scenario()
    a = render_frame(sc, np.array([[5.0, 5.0, 0.0], [7.0, 5.0, 1.0]]), 0.2, size=300)
    b = render_frame(sc, np.array([[5.0, 5.0, 0.0], [7.0, 6.0, 1.0]]), 0.2, size=300)
    c = render_frame(sc, np.array([[5.0, 5.0, 0.0], [7.0, 5.0, 2.5]]), 0.2, size=300)
    assert not np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.array_equal(a, render_frame(sc, np.array([[5, 5, 0], [7, 5, 1.0]]), 0.2, size=300))


def test_lidar_and_trail() -> None:
    sc = make_scenario()
    rng = np.random.default_rng(0)
    n, beams = 12, 36
    poses = np.c_[rng.uniform(4, 16, (n, 2)) * [1, 0.5], rng.uniform(-np.pi, np.pi, n)]
    plain = render_frame(sc, poses, 0.105, size=300)
    lidar = rng.uniform(0.12, 3.5, (n, beams))
    trail = poses[None, :, :2] + np.linspace(-1, 0, 8)[:, None, None]
    drawn = render_frame(sc, poses, 0.105, lidar=lidar, trail=trail, size=300)
    assert drawn.shape == plain.shape
    assert not np.array_equal(drawn, plain)


def test_lidar_beam_zero_is_along_heading() -> None:
    sc = make_scenario()
    pose = np.array([[12.0, 2.0, np.pi / 2]])  # heading +y
    lidar = np.full((1, 4), 0.01)
    lidar[0, 0] = 3.0  # only beam 0 is long
    img = render_frame(sc, pose, 0.1, lidar=lidar, size=400)
    up_r, up_c = expected_pixel(sc, 400, 12.0, 4.0)
    down_r, down_c = expected_pixel(sc, 400, 12.0, 0.5)
    assert tuple(img[up_r, up_c]) != render._FREE
    assert tuple(img[down_r, down_c]) == render._FREE


def test_bad_inputs_raise() -> None:
    sc = make_scenario()
    with pytest.raises(ValueError, match="poses"):
        render_frame(sc, np.zeros((3, 2)), 0.1)
    with pytest.raises(ValueError, match="lidar"):
        render_frame(sc, np.zeros((3, 3)), 0.1, lidar=np.ones((2, 8)))
    with pytest.raises(ValueError, match="trail"):
        render_frame(sc, np.zeros((3, 3)), 0.1, trail=np.ones((5, 3, 3)))
    with pytest.raises(ValueError, match="size"):
        render_frame(sc, np.zeros((3, 3)), 0.1, size=0)


def test_missing_pillow_gives_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "PIL", None)
    with pytest.raises(ImportError, match=r"Pillow: pip install .*\[render\]"):
        render_frame(make_scenario(), np.zeros((1, 3)), 0.1)


def test_import_is_lazy() -> None:
    code = (
        "import sys, flockzoo.render; "
        "assert 'PIL' not in sys.modules and 'matplotlib' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _frames(k: int) -> list[np.ndarray]:
    sc = make_scenario()
    return [render_frame(sc, np.array([[2.0 + i, 5.0, 0.3 * i]]), 0.3, size=120) for i in range(k)]


def test_save_gif_round_trip(tmp_path: Path) -> None:
    from PIL import Image

    frames = _frames(5)
    out = save_gif(frames, tmp_path / "sub" / "episode.gif", fps=20)
    assert out == tmp_path / "sub" / "episode.gif" and out.is_file()
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == 5
        assert gif.size == (frames[0].shape[1], frames[0].shape[0])
        assert gif.info.get("loop") == 0
        assert gif.info.get("duration") == 50


def test_save_rejects_bad_frames(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no frames"):
        save_gif([], tmp_path / "x.gif")
    with pytest.raises(ValueError, match="uint8"):
        save_gif([np.zeros((4, 4, 3))], tmp_path / "x.gif")
    with pytest.raises(ValueError, match="shape"):
        save_gif([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)], tmp_path / "x")


_HAS_FFMPEG = importlib.util.find_spec("imageio_ffmpeg") is not None


@pytest.mark.skipif(_HAS_FFMPEG, reason="imageio-ffmpeg is installed")
def test_save_mp4_without_ffmpeg_says_how_to_install(tmp_path: Path) -> None:
    with pytest.raises(ImportError, match=r"imageio with ffmpeg \(the 'render' extra\): pip"):
        save_mp4(_frames(2), tmp_path / "episode.mp4")


@pytest.mark.skipif(not _HAS_FFMPEG, reason="needs imageio-ffmpeg")
def test_save_mp4(tmp_path: Path) -> None:
    out = save_mp4(_frames(3), tmp_path / "episode.mp4")
    assert out.stat().st_size > 0


def test_human_viewer_reuses_its_image(monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    frames = _frames(2)
    with HumanViewer(title="test") as viewer:
        viewer.show(frames[0])
        assert viewer.is_open
        artist = viewer._image
        viewer.show(frames[1])
        assert viewer._image is artist
        np.testing.assert_array_equal(artist.get_array(), frames[1])
        smaller = frames[1][:50, :60]
        viewer.show(smaller)
        assert viewer._image is artist
    assert not viewer.is_open
    viewer.close()  # idempotent


def test_field_overlay_draws_phi_only_when_asked():
    from flockzoo import flock_v1

    frames = []
    for overlay in (False, True):
        env = flock_v1.parallel_env(9, "corridor", render_mode="rgb_array", render_field=overlay)
        env.reset(seed=0)
        frames.append(env.render())
    plain, drawn = frames
    assert plain.shape == drawn.shape and plain.dtype == drawn.dtype == np.uint8
    assert (plain != drawn).any(axis=-1).mean() > 0.002  # the arrows cover part of the image


# --- the render command's output, checked before the episode is simulated ------------------


def _render_cli(out: object, monkeypatch, capsys) -> tuple[int, str]:
    """`flockzoo render --out OUT` with the simulation made to fail: a refusal must come first."""
    from flockzoo import cli
    from flockzoo.batched import BatchedFlock

    def simulated(*_args, **_kwargs):
        raise AssertionError("the episode was simulated before the output was checked")

    monkeypatch.setattr(BatchedFlock, "step", simulated)
    code = cli.main(["render", "--policy", "boids", "--agents", "4", "--max-cycles", "5",
                     "--no-progress", "--out", str(out)])  # fmt: skip
    return code, capsys.readouterr().err


@pytest.mark.parametrize("name", ["x.png", "x", "x.gif.txt"])
def test_render_refuses_an_unknown_video_suffix_naming_the_accepted_ones(
    tmp_path, monkeypatch, capsys, name
):
    code, err = _render_cli(tmp_path / name, monkeypatch, capsys)
    assert code == 2 and err.count("\n") == 1 and ".gif or .mp4" in err, err
    assert not list(tmp_path.iterdir())


def test_render_mp4_without_ffmpeg_fails_before_simulating_with_the_render_extra(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails as if absent
    code, err = _render_cli(tmp_path / "x.mp4", monkeypatch, capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "imageio with ffmpeg" in err and "[render]" in err and "pip install" in err
    assert not list(tmp_path.iterdir())


def test_render_out_that_is_a_folder_or_under_a_file_is_refused_before_simulating(
    tmp_path, monkeypatch, capsys
):
    code, err = _render_cli("/", monkeypatch, capsys)
    assert code == 2 and err.count("\n") == 1 and "--out / is a folder" in err, err
    (tmp_path / "x.gif").mkdir()
    code, err = _render_cli(tmp_path / "x.gif", monkeypatch, capsys)
    assert code == 2 and err.count("\n") == 1 and "is a folder" in err, err
    (tmp_path / "file").write_text("")
    code, err = _render_cli(tmp_path / "file" / "x.gif", monkeypatch, capsys)
    assert code == 2 and err.count("\n") == 1 and "is a file, not a folder" in err, err


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes anywhere")
def test_render_out_in_a_read_only_folder_is_refused_before_simulating(
    tmp_path, monkeypatch, capsys
):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        code, err = _render_cli(folder / "sub" / "x.gif", monkeypatch, capsys)
    finally:
        folder.chmod(0o755)
    assert code == 2 and err.count("\n") == 1 and f"{folder} is not writable" in err, err


def test_the_writable_check_asks_the_nearest_existing_folder(tmp_path, monkeypatch):
    asked = []
    monkeypatch.setattr(render.os, "access", lambda p, mode: asked.append(Path(p)) or False)
    with pytest.raises(ValueError, match=f"the folder {tmp_path} is not writable"):
        render.check_video_path(tmp_path / "a" / "b" / "x.gif")
    assert asked == [tmp_path]


def test_the_render_bar_ends_at_the_episodes_length_and_is_off_without_a_terminal(
    tmp_path, monkeypatch, capsys
):
    from flockzoo.evaluation import run_render, runners
    from flockzoo.specs import RenderSpec

    spec = RenderSpec(policy="boids", agents=4, max_cycles=1000, frame_every=100,
                      out=str(tmp_path / "x.gif"))  # fmt: skip
    run_render(spec)
    assert "render" not in capsys.readouterr().err  # stderr is not a terminal here
    monkeypatch.setattr(runners, "_show_bar", lambda progress: progress)
    report = run_render(spec)
    steps = len(report.rows)
    assert steps < 1000  # the flock arrives before max_cycles
    assert f"{steps}/{steps}" in capsys.readouterr().err.rsplit("\r", 1)[-1]


# --- the key strip: legend, scale bar and clock ---------------------------------------------


def _poses() -> np.ndarray:
    return np.array([[5.0, 5.0, 0.0], [7.0, 5.0, 1.0]])


def test_the_key_strip_adds_rows_below_an_unchanged_map_with_every_marker_colour():
    sc = make_scenario()
    plain = render_frame(sc, _poses(), 0.2, size=400)
    keyed = render_frame(sc, _poses(), 0.2, size=400, legend=True)
    height = plain.shape[0]
    assert keyed.shape[1] == plain.shape[1] and keyed.shape[0] > height
    np.testing.assert_array_equal(keyed[:height], plain)
    strip = {tuple(p) for p in keyed[height:].reshape(-1, 3).tolist()}
    for colour in (render._PATH, render._GOAL_EDGE, render._OBSTACLE, render._OUTSIDE):
        assert colour in strip, colour
    assert tuple(heading_colors(np.zeros(1))[0]) in strip  # the robot's symbol


def test_the_scale_bar_is_as_long_as_its_metres_on_the_map():
    sc = make_scenario(20, 10)
    size = 400
    keyed = render_frame(sc, np.zeros((0, 3)), 0.2, size=size, legend=True)
    strip = keyed[render_frame(sc, np.zeros((0, 3)), 0.2, size=size).shape[0] :]
    ink = (strip == render._KEY_INK).all(axis=-1)  # (rows, W)
    longest = max(_longest_run(row) for row in ink)
    metres = render.scale_bar_length(20.0)
    scale = size / (20.0 * (1 + 2 * MARGIN))  # pixels per metre
    assert metres == 2.0
    assert abs(longest - metres * scale) <= 2


def _longest_run(row: np.ndarray) -> int:
    best = run = 0
    for on in row.tolist():
        run = run + 1 if on else 0
        best = max(best, run)
    return best


@pytest.mark.parametrize(
    ("width", "metres"), [(0.3, 0.1), (6.0, 1.0), (10.0, 2.0), (30.0, 5.0), (60.0, 10.0)]
)
def test_the_scale_bar_is_a_round_length_of_at_most_a_fifth_of_the_map(width, metres):
    assert render.scale_bar_length(width) == metres


def test_the_clock_changes_only_its_own_corner_of_the_strip():
    sc = make_scenario()
    early = render_frame(sc, _poses(), 0.2, size=400, clock=1.0)
    late = render_frame(sc, _poses(), 0.2, size=400, clock=12.3)
    assert np.array_equal(early, render_frame(sc, _poses(), 0.2, size=400, clock=1.0))
    rows, cols = np.nonzero((early != late).any(axis=-1))
    map_height = render_frame(sc, _poses(), 0.2, size=400).shape[0]
    assert len(rows) > 20  # the digits were redrawn
    assert rows.min() >= map_height and cols.max() < early.shape[1] / 4


def test_render_command_draws_the_clock_and_legend_on_every_frame(tmp_path, monkeypatch):
    from PIL import Image

    from flockzoo.evaluation import run_render
    from flockzoo.specs import RenderSpec

    drawn: list[tuple[tuple, dict, np.ndarray]] = []
    original = render.render_frame

    def recording(*args, **kwargs):
        frame = original(*args, **kwargs)
        drawn.append((args, kwargs, frame))
        return frame

    monkeypatch.setattr(render, "render_frame", recording)
    spec = RenderSpec(policy="boids", agents=9, max_cycles=6, frame_every=2, progress=False,
                      out=str(tmp_path / "x.gif"))  # fmt: skip
    run_render(spec)
    assert [kwargs["legend"] for _, kwargs, _ in drawn] == [True] * 4
    assert [kwargs["clock"] for _, kwargs, _ in drawn] == pytest.approx([0.0, 0.2, 0.4, 0.6])
    (args, _, first), (_, _, last) = drawn[0], drawn[-1]
    assert len(args[1]) == 9
    map_height = original(*args).shape[0]  # the same world without the strip
    height, width = first.shape[:2]
    clock = (slice(map_height, height), slice(0, width // 4))
    assert (first[clock] != last[clock]).any(axis=-1).sum() > 20
    with Image.open(tmp_path / "x.gif") as gif:
        assert gif.n_frames == 4 and gif.size == (width, height)
