"""An animated GIF of one variant of a run: the arm as a stick figure, from the saved files.

The arm is the run's own: :meth:`limb_mpc.diagrams.run_folder.SavedRun.arm` rebuilds it from the
resolved ``scenario.yaml``, and the joints are drawn where its DH kinematics put them, the
origins of DH frames 0..n (:func:`limb_mpc.systems.body.dynamics.link_poses`), shoulder first. An
arm that stays in the world x-y plane over the whole run (the thesis's planar limb) is drawn in that
plane; any other is drawn as two projections side by side, the front view (x right, y up) and
the top view seen from +y (x right, -z up), on the same scale.

A disturbance acts at its point of its link's DH frame (``disturbance_points``), carried to the
world by that link's pose, and is drawn as an arrow whose head touches that point, pointing
along the world force, as the thesis's Figure 21 marks the push; its label is the force's
magnitude. The desired posture ``qd`` is a faded ghost with a circle at its fingertip, Figure
21's goal; in a reaching task (``desired_times``, ``desired_postures``) the ghost is the posture
active at each frame.

Arrays read (``<variant>/<name>`` in ``timeseries.npz``): ``t``, ``q``, ``qd``, ``force``,
``disturbance_links``, ``disturbance_points``; and the arm from ``scenario.yaml``.
"""

import contextlib
import os
from pathlib import Path

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from limb_mpc.diagrams.plots import run_title, variant_label
from limb_mpc.diagrams.run_folder import (RunFolderError, animations_folder, fitting_name,
                                          load_run_to_draw)
from limb_mpc.systems.body.dynamics import link_poses

__all__ = ["joint_positions", "disturbance_points", "desired_ghosts", "frame_indices",
           "is_planar", "default_animation_path", "animate_run"]

# The longest force arrow of a run spans this fraction of the arm's reach, whatever its newtons.
ARROW_REACH_FRACTION = 0.35
# Positions off the x-y plane by less than this (m) count as in it.
_PLANE_TOLERANCE = 1e-9
# The views of a spatial arm: (name, horizontal world axis, vertical world axis, flip vertical).
# Seen from +y with x to the right, the screen's up is -z, hence the flip of the top view.
_FRONT = ("front", 0, 1, False)
_TOP = ("top, seen from +y", 0, 2, True)
_AXIS_NAMES = "xyz"


def joint_positions(params, q) -> np.ndarray:
    """World positions (..., n + 1, 3) m of the origins of DH frames 0..n (the shoulder, the
    joints and the fingertip) for joint angles q (..., n) rad: frame 0 is the world's."""
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, params.num_joints)
    points = np.zeros((flat.shape[0], params.num_joints + 1, 3))
    for k, posture in enumerate(flat):
        points[k, 1:] = link_poses(params, posture)[:, :3, 3]
    return points.reshape(q.shape[:-1] + (params.num_joints + 1, 3))


def disturbance_points(params, q, links, points) -> np.ndarray:
    """World points (m, 3) m where each disturbance acts, for one posture q (n,) rad: the point
    ``points[k]`` (3,) m of DH frame ``links[k]`` (1..n)."""
    poses = link_poses(params, np.asarray(q, dtype=float))
    links = np.asarray(links, dtype=int)
    local = np.asarray(points, dtype=float).reshape(-1, 3)
    world = [poses[link - 1, :3, :3] @ point + poses[link - 1, :3, 3]
             for link, point in zip(links, local)]
    return np.array(world).reshape(-1, 3)


def is_planar(positions) -> bool:
    """Whether every position (..., 3) lies in the world x-y plane."""
    return bool(np.all(np.abs(np.asarray(positions)[..., 2]) <= _PLANE_TOLERANCE))


def frame_indices(t, fps: float) -> np.ndarray:
    """Sample indices to show at ``fps`` frames per second of simulated time: frame k shows
    the latest sample at or before ``t[0] + k / fps``, through the last sample's time."""
    t = np.asarray(t, dtype=float)
    if fps <= 0:
        raise ValueError(f"fps: must be > 0, got {fps}")
    # The small tolerance keeps a frame that lands on the final sample despite round-off.
    count = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    frame_times = t[0] + np.arange(count) / fps
    return np.clip(np.searchsorted(t, frame_times + 1e-12, side="right") - 1, 0, t.size - 1)


def default_animation_path(run_dir, variant: str) -> Path:
    """``<run_dir>.animations/<variant>.gif``: beside the run folder, which a rerun replaces."""
    return animations_folder(run_dir) / f"{variant}.gif"


def animate_run(run_dir, variant: str | None = None, out=None, fps: int = 20) -> Path:
    """Write a GIF of ``variant`` (the run's first by default) and return its path
    (:func:`default_animation_path` unless ``out`` is given). One frame per 1/fps s of
    simulated time, played in real time."""
    run_dir = Path(run_dir)
    saved = load_run_to_draw(run_dir)
    if not saved.variants:
        raise ValueError(f"{run_dir}: holds no variant arrays")
    variant = variant or next(iter(saved.variants))
    if variant not in saved.variants:
        raise ValueError(f"variant: must be one of {', '.join(saved.variants)}, got {variant!r}")
    arrays = saved.variants[variant]
    params = saved.arm(variant)
    if out is None:
        out = default_animation_path(run_dir, variant)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)  # beside the run folder, ours to make
        except OSError as error:
            raise RunFolderError(f"{out.parent}: cannot make the folder of the animations: "
                                 f"{error.strerror or error}") from None
    out = _check_output(Path(out))

    t, q, qd = arrays["t"], np.atleast_2d(arrays["q"]), arrays["qd"]
    links = np.asarray(arrays.get("disturbance_links", np.zeros(0)), dtype=int)
    local_points = np.asarray(arrays.get("disturbance_points", np.zeros((0, 3))), dtype=float)
    forces = np.asarray(arrays.get("force", np.zeros((t.size, 0))), dtype=float)
    forces = forces.reshape(t.size, -1, 3)[:, :links.size]
    path = joint_positions(params, q)  # every sample's joints, for the view box and the trail
    ghosts, active_ghost = desired_ghosts(params, arrays, t, qd)
    ghost = ghosts[0]
    # The chain's length: frame i's origin is sqrt(a_i^2 + d_i^2) from frame i-1's, always.
    reach = max(float(np.sum(np.hypot(params.a, params.d))), 1e-3)
    peak_force = float(np.max(np.linalg.norm(forces, axis=-1), initial=0.0))
    metres_per_newton = ARROW_REACH_FRACTION * reach / peak_force if peak_force > 0 else 0.0
    active = np.linalg.norm(forces, axis=-1) > 0
    planar = (is_planar(path) and all(is_planar(g) for g in ghosts)
              and not np.any(np.abs(forces[..., 2]) > 0))
    views = [_FRONT] if planar else [_FRONT, _TOP]

    figure = Figure(figsize=(5.0 * len(views), 5.0), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(views), squeeze=False)[0]
    everything = np.concatenate([path.reshape(-1, 3), *ghosts])
    # One scale for every view: the largest extent along any world axis, plus room for arrows.
    half = (0.5 * float(np.max(everything.max(axis=0) - everything.min(axis=0)))
            + (ARROW_REACH_FRACTION + 0.08) * reach)
    figure.suptitle(f"{run_title(saved.metrics, run_dir)}: {variant_label(variant)}",
                    fontsize=10)
    drawn = [_View(ax, view, everything, half, ghost, labelled=(i == 0))
             for i, (ax, view) in enumerate(zip(axes, views))]
    if not planar:
        for ax, (name, *_) in zip(axes, views):
            ax.set_title(name, fontsize=9)
    clock = axes[0].text(0.03, 0.96, "", transform=axes[0].transAxes, va="top", fontsize=10,
                         family="monospace")
    # Below the axes, where the moving arm can never run under it.
    figure.legend(loc="outside lower center", ncol=4, fontsize=8, frameon=False,
                  handlelength=1.5, columnspacing=1.0)
    # Lay the figure out once: nothing but the arm, the arrows and the clock changes between
    # frames, and re-running constrained layout for each would double the cost of a frame.
    figure.draw_without_rendering()
    figure.set_layout_engine("none")

    writer = PillowWriter(fps=fps)
    with replacing(out) as partial, writer.saving(figure, str(partial), dpi=80):
        for index in frame_indices(t, fps):
            clock.set_text(f"t = {t[index]:5.2f} s")
            pushed = active[index]
            points = (disturbance_points(params, q[index], links[pushed], local_points[pushed])
                      if pushed.any() else np.zeros((0, 3)))
            for view in drawn:
                view.show_ghost(ghosts[active_ghost[index]])
                view.show(path[index], path[:index + 1, -1], points, forces[index][pushed],
                          metres_per_newton)
            writer.grab_frame()
    return out


@contextlib.contextmanager
def replacing(out: Path, what: str = "animation"):
    """A file beside ``out`` to write, renamed over ``out`` once the block is done, so a failed
    or interrupted writer leaves ``out`` as it was and no partial file; an error writing it
    (a full disk) is a :class:`RunFolderError` naming ``out`` and ``what`` it is."""
    partial = out.with_name(fitting_name(f".{out.stem}", f".partial-{os.getpid()}{out.suffix}"))
    try:
        yield partial
        os.replace(partial, out)
    except OSError as error:
        raise RunFolderError(f"{out}: cannot write the {what}: "
                             f"{error.strerror or error}") from None
    finally:
        partial.unlink(missing_ok=True)


def _check_output(out: Path) -> Path:
    """The GIF file to write: a ``.gif`` path in an existing folder, not itself a folder; a
    :class:`RunFolderError` naming it otherwise, before a frame is drawn."""
    if out.is_dir():
        raise RunFolderError(f"{out}: is a folder; the animation is written to a file (a path "
                             f"ending .gif)")
    if out.suffix.lower() != ".gif":
        raise RunFolderError(f"{out}: must end .gif (the animation is a GIF), got "
                             f"{out.suffix or 'no suffix'}")
    if not out.parent.is_dir():
        why = "is not a folder" if out.parent.exists() else "does not exist"
        raise RunFolderError(f"{out}: its folder {out.parent} {why}")
    return out


class _View:
    """One projection of the arm: its static parts drawn once, the moving ones per frame."""

    def __init__(self, ax, view, everything: np.ndarray, half: float, ghost: np.ndarray,
                 labelled: bool):
        self.ax = ax
        name, self.horizontal, self.vertical, flip = view
        self.arrows = []
        _set_view(ax, everything[:, [self.horizontal, self.vertical]], half, flip)
        ax.grid(True, alpha=0.3)
        ax.set_xlabel(f"{_AXIS_NAMES[self.horizontal]} (m)")
        ax.set_ylabel(f"{_AXIS_NAMES[self.vertical]} (m)")
        label = (lambda text: text) if labelled else (lambda text: None)
        h, v = ghost[:, self.horizontal], ghost[:, self.vertical]
        (self.ghost,) = ax.plot(h, v, "o--", color="0.6", alpha=0.6, linewidth=2, markersize=4,
                                label=label("desired posture"))
        (self.goal,) = ax.plot(h[-1], v[-1], "o", markersize=14, markerfacecolor="none",
                               markeredgecolor="tab:green", label=label("goal"))
        ax.plot(0.0, 0.0, "ks", markersize=8)  # the shoulder, fixed
        (self.trail,) = ax.plot([], [], color="tab:blue", alpha=0.3, linewidth=1,
                                label=label("fingertip path"))
        (self.arm,) = ax.plot([], [], "o-", color="tab:blue", linewidth=4, markersize=7,
                              markerfacecolor="white", label=label("arm"))

    def show_ghost(self, ghost) -> None:
        """Draw the desired posture ``ghost`` (n + 1, 3) and its goal circle."""
        h, v = ghost[:, self.horizontal], ghost[:, self.vertical]
        self.ghost.set_data(h, v)
        self.goal.set_data([h[-1]], [v[-1]])

    def show(self, joints, trail, points, forces, metres_per_newton) -> None:
        """Draw the arm at ``joints`` (n + 1, 3), the fingertip's ``trail`` (k, 3) and each
        force (3,) N as an arrow ending at its world point (3,)."""
        h, v = self.horizontal, self.vertical
        self.arm.set_data(joints[:, h], joints[:, v])
        self.trail.set_data(trail[:, h], trail[:, v])
        for artist in self.arrows:
            artist.remove()
        self.arrows = []
        for point, force in zip(points, forces):
            head = point[[h, v]]
            tail = head - metres_per_newton * force[[h, v]]
            if np.any(tail != head):
                self.arrows.append(self.ax.annotate(
                    "", xy=head, xytext=tail,
                    arrowprops=dict(arrowstyle="-|>", color="tab:red", linewidth=2,
                                    mutation_scale=15)))
            else:  # a force along the line of sight: its point only
                self.arrows += self.ax.plot(*head, "o", color="tab:red", markersize=6)
            self.arrows.append(self.ax.text(*tail, f" {np.linalg.norm(force):.1f} N",
                                            color="tab:red", fontsize=9, ha="left",
                                            va="center"))


def desired_ghosts(params, arrays, t, qd):
    """The joints (n + 1, 3) of each desired posture, and which is active at each sample (N,):
    a reaching task's postures in turn, else ``qd`` throughout."""
    times = np.asarray(arrays.get("desired_times", [0.0]), dtype=float).reshape(-1)
    if times.size > 1 and "desired_postures" in arrays:
        postures = np.asarray(arrays["desired_postures"], dtype=float)
        active = np.maximum(np.searchsorted(times, t, side="right") - 1, 0)
        return [joint_positions(params, posture) for posture in postures], active
    return [joint_positions(params, qd)], np.zeros(len(t), dtype=int)


def _set_view(ax, points: np.ndarray, half: float, flip: bool) -> None:
    """A square, equal-aspect view of half-width ``half`` (m) centred on everything the arm
    visits in this projection, ``points`` (k, 2)."""
    low, high = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (low + high)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    bottom, top = centre[1] - half, centre[1] + half
    ax.set_ylim((top, bottom) if flip else (bottom, top))
    ax.set_aspect("equal")
