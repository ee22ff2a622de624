"""A 3-D replay of one variant of a run as one self-contained HTML page, from the saved files.

The page is a plotly figure with plotly.js inlined (``include_plotlyjs=True``), so it opens
from disk with no network and no server; plotly is the optional extra ``limb-mpc[viewer]``.
What it draws is what :mod:`limb_mpc.diagrams.animation` draws, in 3-D: the arm from its own
DH kinematics (the origins of DH frames 0..n, :func:`~limb_mpc.diagrams.animation.joint_positions`),
each force as an arrow whose head touches its point of application, the desired posture as a
ghost with its goal, and the fingertip's path so far. The world is shown as the README's
conventions set it, y up: the camera's up vector is +y, and it starts looking from +z (the
planar limb's plane face on) turned a little, and can be turned with the mouse. The scene's
axes are fixed over the whole run, so only what moves changes between frames.

One frame per 1/fps s of simulated time (:func:`~limb_mpc.diagrams.animation.frame_indices`);
a slider picks a frame and play/pause buttons run them. A URL fragment ``#t=1.5`` opens the page
at the frame nearest that time (through the slider's own step, as a click on it would), which
lets a headless browser take a screenshot of a chosen frame. The page writes, for tests and
for anyone reading it without a screen, into ``<pre id="replay-state">`` the frame shown and the
arm's joint positions (JSON), and into ``<pre id="replay-errors">`` any script error.
"""

import json
from pathlib import Path

import numpy as np

from limb_mpc.diagrams.animation import (ARROW_REACH_FRACTION, desired_ghosts, replacing,
                                         disturbance_points, frame_indices, joint_positions)
from limb_mpc.diagrams.plots import run_title, variant_label
from limb_mpc.diagrams.run_folder import RunFolderError, load_run_to_draw
from limb_mpc.diagrams.tables import MissingExtraError

__all__ = ["write_replay", "replay_figure", "MissingViewerError"]

# An arrow's head is this fraction of its length (at most that of the reach's 4%).
_HEAD_FRACTION = 0.25
_DIV_ID = "replay"


class MissingViewerError(MissingExtraError):
    """plotly is not installed; the message names the extra that holds it."""


def _plotly():
    try:
        import plotly.graph_objects as go
    except ImportError:
        raise MissingViewerError("limb-mpc animate --html needs plotly, which is not "
                                 "installed: pip install 'limb-mpc[viewer]'") from None
    return go


def _arrow_lines(tails: np.ndarray, heads: np.ndarray, head_length: float) -> np.ndarray:
    """Polyline vertices (k, 3), segments split by NaN rows, of arrows from ``tails`` to
    ``heads`` (m, 3): the shaft and four barbs about its axis. No arrow is one NaN row: a
    trace with no points at all would drop out of the legend."""
    pieces = [np.full(3, np.nan)]
    for tail, head in zip(tails, heads):
        shaft = head - tail
        length = float(np.linalg.norm(shaft))
        if length == 0:
            continue
        axis = shaft / length
        # Two directions across the shaft for the barbs.
        helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
        across = np.cross(axis, helper)
        across /= np.linalg.norm(across)
        other = np.cross(axis, across)
        size = min(_HEAD_FRACTION * length, head_length)
        pieces += [tail, head]
        for barb in (across, -across, other, -other):
            pieces += [np.full(3, np.nan), head, head - size * axis + 0.5 * size * barb]
        pieces.append(np.full(3, np.nan))
    return np.array(pieces, dtype=float).reshape(-1, 3)


def _xyz(points: np.ndarray) -> dict:
    """Plotly's x, y, z lists of points (k, 3), NaN as a gap (None)."""
    return {axis: [None if not np.isfinite(v) else round(float(v), 6) for v in points[:, i]]
            for i, axis in enumerate("xyz")}


def replay_figure(saved, variant: str, fps: int = 20):
    """The plotly ``Figure`` of ``variant`` of a run read by
    :func:`limb_mpc.diagrams.run_folder.load_run`: its traces are the arm, the force arrows,
    the desired posture, the goal and the fingertip's path, one frame per 1/fps s."""
    go = _plotly()
    arrays = saved.variants[variant]
    params = saved.arm(variant)
    t, q, qd = arrays["t"], np.atleast_2d(arrays["q"]), arrays["qd"]
    links = np.asarray(arrays.get("disturbance_links", np.zeros(0)), dtype=int)
    local_points = np.asarray(arrays.get("disturbance_points", np.zeros((0, 3))), dtype=float)
    forces = np.asarray(arrays.get("force", np.zeros((t.size, 0))), dtype=float)
    forces = forces.reshape(t.size, -1, 3)[:, :links.size]
    path = joint_positions(params, q)
    ghosts, active_ghost = desired_ghosts(params, arrays, t, qd)
    reach = max(float(np.sum(np.hypot(params.a, params.d))), 1e-3)
    peak_force = float(np.max(np.linalg.norm(forces, axis=-1), initial=0.0))
    metres_per_newton = ARROW_REACH_FRACTION * reach / peak_force if peak_force > 0 else 0.0
    active = np.linalg.norm(forces, axis=-1) > 0

    def arrows(index):
        pushed = active[index]
        if not pushed.any():
            return _arrow_lines(np.zeros((0, 3)), np.zeros((0, 3)), 0.0)
        heads = disturbance_points(params, q[index], links[pushed], local_points[pushed])
        tails = heads - metres_per_newton * forces[index][pushed]
        return _arrow_lines(tails, heads, 0.04 * reach)

    def traces(index):
        ghost = ghosts[active_ghost[index]]
        return [
            go.Scatter3d(**_xyz(path[index]), mode="lines+markers", name="arm",
                         line=dict(color="#1f77b4", width=9),
                         marker=dict(size=5, color="white", line=dict(color="#1f77b4", width=2))),
            go.Scatter3d(**_xyz(arrows(index)), mode="lines", name="force",
                         line=dict(color="#d62728", width=6)),
            go.Scatter3d(**_xyz(ghost), mode="lines+markers", name="desired posture",
                         opacity=0.45, line=dict(color="gray", width=5, dash="dash"),
                         marker=dict(size=3, color="gray")),
            go.Scatter3d(**_xyz(ghost[-1:]), mode="markers", name="goal",
                         marker=dict(size=9, color="rgba(0,0,0,0)",
                                     line=dict(color="#2ca02c", width=3))),
            go.Scatter3d(**_xyz(path[:index + 1, -1]), mode="lines", name="fingertip path",
                         line=dict(color="#1f77b4", width=2), opacity=0.5),
        ]

    indices = frame_indices(t, fps)
    title = f"{run_title(saved.metrics, saved.folder)}: {variant_label(variant)}"
    names = [f"{t[index]:.3f}" for index in indices]
    frames = [go.Frame(name=name, data=traces(index),
                       layout=dict(title=dict(text=f"{title}, t = {t[index]:5.2f} s")))
              for name, index in zip(names, indices)]

    everything = np.concatenate([path.reshape(-1, 3), *ghosts])
    centre = 0.5 * (everything.max(axis=0) + everything.min(axis=0))
    half = (0.5 * float(np.max(everything.max(axis=0) - everything.min(axis=0)))
            + (ARROW_REACH_FRACTION + 0.08) * reach)
    axis = dict(autorange=False, zeroline=False, showspikes=False)
    scene = dict(xaxis=dict(title="x (m)", range=[centre[0] - half, centre[0] + half], **axis),
                 yaxis=dict(title="y (m)", range=[centre[1] - half, centre[1] + half], **axis),
                 zaxis=dict(title="z (m)", range=[centre[2] - half, centre[2] + half], **axis),
                 aspectmode="cube",
                 camera=dict(up=dict(x=0, y=1, z=0), eye=dict(x=0.5, y=0.38, z=1.35)))
    frame_args = dict(mode="immediate", frame=dict(duration=0, redraw=True),
                      transition=dict(duration=0))
    play = dict(frame=dict(duration=round(1000 / fps), redraw=True), fromcurrent=True,
                transition=dict(duration=0), mode="immediate")
    # A label every whole second keeps the slider readable; every step carries its time.
    slider = dict(active=0, x=0.14, len=0.84, y=0.0, yanchor="top", pad=dict(t=10, b=10),
                  currentvalue=dict(visible=False),
                  steps=[dict(label=_tick(t[index], k, fps), value=name, method="animate",
                              args=[[name], frame_args])
                         for k, (name, index) in enumerate(zip(names, indices))])
    buttons = dict(type="buttons", direction="left", x=0.0, y=0.0, xanchor="left",
                   yanchor="top", pad=dict(r=10, t=10), showactive=False,
                   buttons=[dict(label="play", method="animate", args=[None, play]),
                            dict(label="pause", method="animate", args=[[None], frame_args])])
    figure = go.Figure(
        data=traces(indices[0]), frames=frames,
        layout=dict(title=dict(text=f"{title}, t = {t[indices[0]]:5.2f} s"), scene=scene,
                    sliders=[slider], updatemenus=[buttons], margin=dict(l=0, r=0, t=40, b=70),
                    legend=dict(x=0.01, y=0.98), uirevision="replay"))
    return figure


def _tick(time_s: float, frame: int, fps: int) -> str:
    return f"{time_s:g} s" if frame % fps == 0 else ""


# Runs before plotly.js: any error on the page is written into the page itself.
_HEAD_SCRIPT = """<script>
window.replayErrors = [];
function replayRecord(text) {
  window.replayErrors.push(String(text));
  var pre = document.getElementById("replay-errors");
  if (pre) { pre.textContent = window.replayErrors.join("\\n"); }
}
window.addEventListener("error", function (e) { replayRecord(e.message); });
window.addEventListener("unhandledrejection", function (e) { replayRecord(e.reason); });
(function () {
  var original = console.error;
  console.error = function () { replayRecord(Array.prototype.join.call(arguments, " "));
                                original.apply(console, arguments); };
})();
</script>"""

# Runs once the figure is drawn (plotly's post_script; {plot_id} is the figure's div).
_POST_SCRIPT = """
var gd = document.getElementById("{plot_id}");
function replayShowState() {
  var arm = gd.data[0];
  var slider = gd.layout.sliders[0];
  document.getElementById("replay-state").textContent = JSON.stringify({
    frame: slider.active, t: parseFloat(slider.steps[slider.active].value),
    arm: arm.x.map(function (x, i) { return [x, arm.y[i], arm.z[i]]; })});
}
function replayGoTo(step) {
  var slider = gd.layout.sliders[0];
  var args = slider.steps[step].args;
  return Plotly.animate(gd, args[0], args[1]).then(function () {
    return Plotly.relayout(gd, {"sliders[0].active": step}); });
}
function replayFromHash() {
  var match = /t=([-+0-9.eE]+)/.exec(window.location.hash);
  if (!match) { return Promise.resolve(); }
  var wanted = parseFloat(match[1]);
  var steps = gd.layout.sliders[0].steps;
  var best = 0;
  steps.forEach(function (step, i) {
    if (Math.abs(parseFloat(step.value) - wanted) <
        Math.abs(parseFloat(steps[best].value) - wanted)) { best = i; } });
  return replayGoTo(best);
}
gd.on("plotly_animated", replayShowState);
window.addEventListener("hashchange", replayFromHash);
replayFromHash().then(function () {
  replayShowState();
  document.body.setAttribute("data-replay-ready", "true");
}).catch(replayRecord);
"""


def write_replay(run_dir, out, variant: str | None = None, fps: int = 20) -> Path:
    """Write the replay page of ``variant`` (the run's first by default) to ``out`` (a
    ``.html`` file in an existing folder) and return its path. A damaged folder or a bad
    ``out`` raise :class:`~limb_mpc.diagrams.run_folder.RunFolderError` before anything is
    written; without plotly, :class:`MissingViewerError`."""
    _plotly()
    run_dir, out = Path(run_dir), Path(out)
    if out.is_dir():
        raise RunFolderError(f"{out}: --html: is a folder; the replay is written to a file (a "
                             f"path ending .html)")
    if out.suffix.lower() not in (".html", ".htm"):
        raise RunFolderError(f"{out}: --html: must end .html, got "
                             f"{out.suffix or 'no suffix'}")
    if not out.parent.is_dir():
        why = "is not a folder" if out.parent.exists() else "does not exist"
        raise RunFolderError(f"{out}: --html: its folder {out.parent} {why}")
    saved = load_run_to_draw(run_dir)
    variant = variant or next(iter(saved.variants))
    if variant not in saved.variants:
        raise ValueError(f"variant: must be one of {', '.join(saved.variants)}, got {variant!r}")
    figure = replay_figure(saved, variant, fps)
    body = figure.to_html(full_html=False, include_plotlyjs=True, div_id=_DIV_ID,
                          post_script=_POST_SCRIPT, auto_play=False,
                          default_width="100%", default_height="92vh",
                          config=dict(displaylogo=False, responsive=True))
    title = json.dumps(f"limb-mpc replay: {run_title(saved.metrics, run_dir)} "
                       f"{variant}")[1:-1].replace("<", "&lt;")
    page = (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{title}</title>\n{_HEAD_SCRIPT}\n</head>\n<body style=\"margin:0\">\n"
            # Before the figure, whose scripts write into them as soon as it is drawn.
            f"<pre id=\"replay-errors\" style=\"color:#b00;margin:0\"></pre>\n"
            f"<pre id=\"replay-state\" style=\"display:none\"></pre>\n"
            f"{body}\n</body>\n</html>\n")
    with replacing(out, "replay") as partial:
        partial.write_text(page, encoding="utf-8")
    return out
