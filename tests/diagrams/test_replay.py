"""The 3-D replay page of ``limb-mpc animate RUN --html``: what the figure holds, checked against
the arm's DH kinematics, and the page itself in a real headless Chromium."""

import json
import re
import sys

import numpy as np
import pytest
from PIL import Image, ImageChops

from limb_mpc.cli import main
from limb_mpc.diagrams import replay
from limb_mpc.diagrams.run_folder import RunFolderError, load_run
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from tests import browser
from tests.synthetic_runs import SPATIAL_Q0, make_run_folder

pytest.importorskip("plotly", reason="the replay needs limb-mpc[viewer] (plotly)")

SPATIAL = ArmParameters.spatial_arm_7dof()


@pytest.fixture(scope="module")
def spatial_run(tmp_path_factory):
    return make_run_folder(tmp_path_factory.mktemp("spatial") / "run", ("unknown", "known"),
                           scenario="spatial_case", arm=SPATIAL)


@pytest.fixture(scope="module")
def spatial_page(spatial_run, tmp_path_factory):
    return replay.write_replay(spatial_run, tmp_path_factory.mktemp("page") / "replay.html",
                               variant="known", fps=10)


def _frame_origins(q) -> np.ndarray:
    """The origins of DH frames 0..n, from the transforms of the recursion (thesis eq 2.3)."""
    return np.vstack([np.zeros(3), dynamics.link_poses(SPATIAL, np.asarray(q))[:, :3, 3]])


def _points(trace) -> np.ndarray:
    return np.column_stack([[np.nan if v is None else v for v in trace[axis]]
                            for axis in "xyz"])


def test_each_frame_draws_the_arm_where_its_dh_kinematics_put_it(spatial_run):
    saved = load_run(spatial_run)
    figure = replay.replay_figure(saved, "known", fps=10)
    arrays = saved.variants["known"]
    t = arrays["t"]
    assert len(figure.frames) == 21  # 2 s at 10 frames per second, both ends
    for frame in figure.frames[::5]:
        index = int(np.argmin(np.abs(t - float(frame.name))))
        np.testing.assert_allclose(_points(frame.data[0]), _frame_origins(arrays["q"][index]),
                                   atol=1e-6)
    np.testing.assert_allclose(_points(figure.frames[0].data[2]), _frame_origins(np.zeros(7)),
                               atol=1e-6)  # the ghost of qd = 0


def test_the_force_arrow_ends_at_the_pushed_point_along_the_force(spatial_run):
    saved = load_run(spatial_run)
    figure = replay.replay_figure(saved, "known", fps=10)
    arrays = saved.variants["known"]
    during = next(frame for frame in figure.frames if 0.5 <= float(frame.name) <= 1.4)
    before = figure.frames[0]
    assert np.isnan(_points(before.data[1])).all()  # no push at t = 0, no arrow
    arrow = _points(during.data[1])
    tail, head = arrow[1], arrow[2]
    index = int(np.argmin(np.abs(arrays["t"] - float(during.name))))
    pose = dynamics.link_poses(SPATIAL, arrays["q"][index])[4]  # link 5's frame
    np.testing.assert_allclose(head, pose[:3, :3] @ [0.0, -0.12, 0.0] + pose[:3, 3], atol=1e-6)
    direction = (head - tail) / np.linalg.norm(head - tail)
    np.testing.assert_allclose(direction, [0.0, 0.6, 0.8], atol=1e-6)


def test_the_page_is_self_contained(spatial_page):
    html = spatial_page.read_text(encoding="utf-8")
    assert not re.search(r"<script[^>]+src=", html)  # plotly.js inlined, nothing fetched
    assert "plotly.js v" in html or "plotly.min.js" in html or "Plotly" in html
    assert len(html) > 1_000_000  # the bundle itself
    assert 'id="replay-state"' in html and 'id="replay-errors"' in html


def test_cli_writes_the_page_and_refuses_a_bad_path(spatial_run, tmp_path, capsys):
    out = tmp_path / "arm.html"
    assert main(["animate", str(spatial_run), "--html", str(out), "--fps", "5"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert out.stat().st_size > 1_000_000
    assert main(["animate", str(spatial_run), "--html", str(tmp_path / "arm.gif")]) == 2
    assert "--html: must end .html" in capsys.readouterr().err
    assert main(["animate", str(spatial_run), "--html", str(tmp_path / "no" / "a.html")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["animate", str(spatial_run), "--html", str(out), "--out",
                 str(tmp_path / "a.gif")]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_without_plotly_the_error_names_the_extra(spatial_run, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "plotly", None)
    monkeypatch.setitem(sys.modules, "plotly.graph_objects", None)
    with pytest.raises(replay.MissingViewerError, match=r"limb-mpc\[viewer\]"):
        replay.write_replay(spatial_run, tmp_path / "a.html")
    assert main(["animate", str(spatial_run), "--html", str(tmp_path / "a.html")]) == 2
    assert "pip install 'limb-mpc[viewer]'" in capsys.readouterr().err
    with pytest.raises(RunFolderError):
        monkeypatch.undo()
        replay.write_replay(spatial_run, tmp_path / "a.txt")


# ------------------------------------------------------------------------ in a real browser
needs_chromium = pytest.mark.skipif(
    browser.chromium() is None,
    reason="no chromium on the PATH (Debian: apt-get install chromium; .ci/run installs it "
           "where it can)")


def _state(dom: str) -> dict:
    match = re.search(r'<pre id="replay-state"[^>]*>([^<]*)</pre>', dom)
    assert match and match.group(1), "the page never reported its state"
    return json.loads(match.group(1))


def _errors(dom: str) -> str:
    return re.search(r'<pre id="replay-errors"[^>]*>([^<]*)</pre>', dom).group(1)


@pytest.mark.slow
@pytest.mark.browser
@needs_chromium
def test_the_page_loads_without_errors_and_the_slider_moves_the_arm(spatial_page):
    early_dom, early_log = browser.dump_dom(spatial_page, "#t=0.3")
    late_dom, late_log = browser.dump_dom(spatial_page, "#t=1.2")
    for dom, log in ((early_dom, early_log), (late_dom, late_log)):
        assert 'data-replay-ready="true"' in dom
        assert _errors(dom) == ""
        assert browser.console_errors(log) == []
    early, late = _state(early_dom), _state(late_dom)
    # The fragment goes through the slider's own steps: frame k of 10 per second.
    assert (early["frame"], early["t"]) == (3, 0.3)
    assert (late["frame"], late["t"]) == (12, 1.2)
    # The synthetic run's known variant (tests/synthetic_runs.py) at those times.
    q = np.array(SPATIAL_Q0) * np.exp(-6 * np.array([[0.3], [1.2]]))
    q[1] += 0.05 * np.resize([1.0, -0.5, 0.2], 7)  # known's offset while pushed (0.4-1.5 s)
    np.testing.assert_allclose(early["arm"], _frame_origins(q[0]), atol=2e-6)
    np.testing.assert_allclose(late["arm"], _frame_origins(q[1]), atol=2e-6)


@pytest.mark.slow
@pytest.mark.browser
@needs_chromium
def test_screenshots_of_the_seven_joint_arm_differ_where_it_moved(spatial_page, tmp_path):
    size = (1000, 800)
    shots = []
    for time_s in (0.3, 1.2):
        path = tmp_path / f"t{time_s}.png"
        log = browser.screenshot(spatial_page, path, f"#t={time_s}", size)
        assert browser.console_errors(log) == []
        shots.append(Image.open(path).convert("RGB"))
    assert shots[0].size == shots[1].size == size
    difference = np.asarray(ImageChops.difference(*shots)).max(axis=2) > 40
    assert difference.sum() > 500  # the arm moved
    # The scene's fixed parts stay put: the legend (top left) and the axes' box corners.
    assert not difference[40:160, :150].any()
    # What changed lies in the title's clock, the scene and the slider's knob, nowhere else:
    # the scene's middle holds most of it.
    middle = difference[100:560, 150:850].sum()
    assert middle > 0.6 * difference.sum()


def test_the_planar_limb_is_drawn_in_its_plane_with_its_push(tmp_path):
    folder = make_run_folder(tmp_path / "planar", ("known",))
    saved = load_run(folder)
    figure = replay.replay_figure(saved, "known", fps=5)
    limb = ArmParameters.upper_limb_50th()
    arrays = saved.variants["known"]
    for frame in figure.frames:
        index = int(np.argmin(np.abs(arrays["t"] - float(frame.name))))
        arm = _points(frame.data[0])
        np.testing.assert_allclose(arm[1:], dynamics.link_poses(limb, arrays["q"][index])
                                   [:, :3, 3], atol=1e-6)
        assert np.all(arm[:, 2] == 0)  # the thesis's limb stays in the x-y plane
    pushed = _points(figure.frames[5].data[1])  # t = 1.0 s, the 4 N push up at the elbow
    np.testing.assert_allclose(pushed[2], _points(figure.frames[5].data[0])[1], atol=1e-6)
    assert pushed[2, 1] > pushed[1, 1]  # the arrow points up, its head at the elbow
