"""Figures are drawn from a run folder's saved files alone, headless, as valid PNGs."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from limb_mpc.diagrams import plots
from limb_mpc.diagrams.run_folder import load_run
from limb_mpc.systems.body.arm_parameters import ArmParameters
from tests.synthetic_runs import make_run_folder

REPO = Path(__file__).resolve().parents[2]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_valid_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    assert path.stat().st_size > 20_000
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        width, height = image.size
    assert 800 <= width <= 2000 and 500 <= height <= 3000


@pytest.mark.slow
def test_angle_error_and_torque_figures_are_valid_pngs(tmp_path):
    run_dir = make_run_folder(tmp_path / "run")
    paths = plots.plot_run(run_dir)
    assert [p.name for p in paths] == ["angle_error.png", "torque.png"]
    for path in paths:
        assert path.parent == run_dir
        assert_valid_png(path)


@pytest.mark.slow
def test_window_variants_add_the_cumulative_sum_of_squares_figure(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", ("window_1", "window_2", "window_3"))
    paths = plots.plot_run(run_dir)
    assert [p.name for p in paths] == ["angle_error.png", "torque.png", "cumulative_sq.png"]
    assert_valid_png(paths[-1])


@pytest.mark.slow
def test_cumulative_figure_on_request_and_not_by_default_for_kinds(tmp_path):
    run_dir = make_run_folder(tmp_path / "run")
    assert not (run_dir / "cumulative_sq.png").exists()
    plots.plot_run(run_dir)
    assert not (run_dir / "cumulative_sq.png").exists()
    plots.plot_run(run_dir, cumulative=True)
    assert_valid_png(run_dir / "cumulative_sq.png")


@pytest.mark.slow
def test_plot_run_needs_only_the_saved_files(tmp_path):
    # The folder is moved after writing, and the plotting runs in a fresh interpreter in which
    # pydrake cannot be imported: only the run's saved files are there to read.
    written = make_run_folder(tmp_path / "written")
    moved = tmp_path / "moved"
    shutil.move(str(written), moved)
    assert sorted(p.name for p in moved.iterdir()) == ["metrics.json", "scenario.yaml",
                                                       "timeseries.npz"]
    script = ("import sys; sys.modules['pydrake'] = None\n"
              f"sys.path.insert(0, {str(REPO)!r})\n"
              "from limb_mpc.diagrams.plots import plot_run\n"
              f"print([p.name for p in plot_run({str(moved)!r})])\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"}, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "angle_error.png" in done.stdout
    for name in ("angle_error.png", "torque.png"):
        assert_valid_png(moved / name)


@pytest.mark.slow
def test_run_without_disturbances_plots(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", ("window_2",), window=(0.0, 0.0))
    with np.load(run_dir / "timeseries.npz") as saved:
        arrays = dict(saved)
    arrays["window_2/disturbance_windows"] = np.zeros((0, 2))
    arrays["window_2/disturbance_kinds"] = np.array([], dtype=str)
    np.savez(run_dir / "timeseries.npz", **arrays)
    for path in plots.plot_run(run_dir):
        assert_valid_png(path)


def test_title_names_the_scenario_from_metrics_json(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", scenario="case1_constant")
    run_metrics = load_run(run_dir).metrics
    assert plots.run_title(run_metrics, run_dir) == "case1_constant"
    assert plots.run_title({"scenario": {"name": "case2"}}, run_dir) == "case2"
    assert plots.run_title({}, run_dir) == "run"


def test_kinds_keep_their_colours_and_other_variants_do_not_share_one():
    colours = plots.variant_colors(["known", "window_1", "unknown", "measured"])
    assert colours["known"] == "tab:blue" and colours["unknown"] == "tab:red"
    assert len(set(colours.values())) == 4
    assert plots.variant_label("window_1") == "window 1 step"
    assert plots.variant_label("window_3") == "window 3 steps"


def test_missing_timeseries_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        plots.plot_run(tmp_path)


def test_joints_beyond_four_are_laid_out_in_two_columns():
    assert plots.joint_grid(3) == (3, 1)
    assert plots.joint_grid(4) == (4, 1)
    assert plots.joint_grid(5) == (3, 2)
    assert plots.joint_grid(7) == (4, 2)


@pytest.mark.slow
def test_seven_joint_figures_give_every_joint_a_readable_subplot(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", arm=ArmParameters.spatial_arm_7dof())
    assert load_run(run_dir).variants["known"]["q"].shape[1] == 7
    paths = plots.plot_run(run_dir)
    assert [p.name for p in paths] == ["angle_error.png", "torque.png"]
    for path in paths:
        assert_valid_png(path)
        with Image.open(path) as image:
            width, height = image.size
        # Four rows of two, each at least as tall as the rows of the 3-joint figure's 2.1 in.
        assert width >= 1500 and height <= 1.5 * width
    three = plots.plot_run(make_run_folder(tmp_path / "three"))[0]
    with Image.open(three) as image:
        three_joint_height = image.size[1]
    with Image.open(paths[0]) as image:
        assert image.size[1] <= 1.4 * three_joint_height  # 7 joints in 4 rows, not 7


@pytest.mark.slow
def test_seven_joint_figure_draws_one_subplot_per_joint_labelled_in_order(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", ("unknown",), arm=ArmParameters.spatial_arm_7dof())
    variants = load_run(run_dir).variants
    figure, axes = plots._new_figure(4, "t", 2, 7)
    assert len(axes) == 7 and len([ax for ax in figure.axes if ax.get_visible()]) == 7
    # Down the first column, then the second.
    assert [(ax.get_subplotspec().rowspan.start, ax.get_subplotspec().colspan.start)
            for ax in axes] == [(0, 0), (1, 0), (2, 0), (3, 0), (0, 1), (1, 1), (2, 1)]
    path = plots.plot_angle_error(variants, "spatial", tmp_path / "angle_error.png")
    assert_valid_png(path)


def _drawn_figures(monkeypatch, draw) -> list:
    """The figures ``draw()`` saves, drawn as saved."""
    figures = []
    save = plots._save

    def keep(figure, path, dpi):
        save(figure, path, dpi)
        figures.append(figure)

    monkeypatch.setattr(plots, "_save", keep)
    draw()
    return figures


@pytest.mark.slow
def test_titles_sit_on_their_axes_and_clear_of_a_y_offset_text(tmp_path, monkeypatch):
    # Joint 3 held within 1e-7 rad of 0.1 rad: its y axis needs an offset text ("+1e-1" above
    # the axis, on the left), beside the note of its off-scale limits (on the right). Torques
    # of 1e4 N m: the sum of squares reaches 1e8, its axis's "1e8" under the left-hand title.
    run_dir = tmp_path / "run"
    make_run_folder(run_dir, ("unknown",))
    arrays = dict(load_run(run_dir).variants["unknown"])
    q = arrays["q"].copy()
    q[:, 2] = 0.1 + 1e-7 * np.sin(arrays["t"])
    arrays["q"], arrays["tau"] = q, 1e4 * arrays["tau"]

    def draw():
        plots.plot_angle_error({"unknown": arrays}, "offset", tmp_path / "angle_error.png")
        plots.plot_cumulative_sq({"unknown": arrays}, "offset", tmp_path / "cumulative.png")

    figures = _drawn_figures(monkeypatch, draw)
    checked = {"placed": 0, "beside an offset": 0}
    for figure in figures:
        figure.canvas.draw()  # at the canvas's own dpi, for the boxes measured below
        renderer = figure.canvas.get_renderer()
        for ax in figure.axes + [inset for ax in figure.axes for inset in ax.child_axes]:
            for title in (ax.title, ax._left_title, ax._right_title):
                if not title.get_text():
                    continue
                offset = ax.yaxis.offsetText
                if offset.get_visible() and offset.get_text():
                    box = title.get_window_extent(renderer)
                    assert not box.overlaps(offset.get_window_extent(renderer)), title.get_text()
                    checked["beside an offset"] += 1
                else:
                    assert title.get_position()[1] == 1.0, title.get_text()
                    checked["placed"] += 1
    assert checked["beside an offset"] >= 2 and checked["placed"] >= 3  # the insets' too
