"""Figures of a run in the layout of the thesis's Figures 9-20, drawn from its saved files only.

A run folder (:mod:`limb_mpc.diagrams.run_folder`) holds ``timeseries.npz``, the arrays of each
variant, and ``metrics.json``, whose ``"scenario"`` names the run. :func:`plot_run` writes

* ``angle_error.png``: joint-angle error ``q - qd`` (rad), one subplot per joint on a shared time
  axis, every variant overlaid (Figures 9, 11, 13, 17, 19); an arm of more than four joints
  gets two columns of subplots (:func:`joint_grid`) so each stays as tall as the thesis's;
* ``torque.png``: joint torque (N m) per joint, drawn as the zero-order hold it is, with the
  torque limits dashed (Figures 10, 12, 14, 18, 20);
* ``cumulative_sq.png``: the running integrals ``integral sum_i (q_i - qd_i)^2 dt`` and
  ``integral sum_i tau_i^2 dt`` (Figures 15-16), for window-size comparisons or on request.

With a hand target (a scenario's ``desired``) two more:

* ``hand_error.png``: the hand's distance from its target (m) over time, every variant overlaid;
* ``hand_path.png``: the hand's path in the world x-y plane with each target marked and
  numbered in the order they become active.

Disturbance windows are shaded on every time axis, and the times at which a reaching task's
desired posture changes are marked by dotted lines; the angle error is taken against the posture
active at each sample. Figures are drawn on Matplotlib's Agg canvas
directly, never through pyplot, so plotting is headless whatever the environment's backend is.

``limb-mpc plot RUN_DIR`` redraws a run's figures.
"""

import math
from pathlib import Path

import numpy as np
from matplotlib import rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from limb_mpc.diagrams import metrics
from limb_mpc.diagrams.run_folder import TIMESERIES_FILE, load_run_to_draw

__all__ = ["plot_run", "plot_sweep", "key_label", "variant_label", "variant_colors", "run_title", "joint_grid",
           "plot_hand_error", "plot_hand_path"]

WINDOW_PREFIX = "window_"
# Up to this many joints the subplots are stacked in one column, as in the thesis's figures;
# beyond, they fill two columns, so that 7 joints get axes as tall as 4 do.
_ONE_COLUMN_JOINTS = 4

# The thesis's three disturbance kinds keep one colour in every figure, so that unknown/measured/
# known read the same way from Figure 9 to Figure 14; other variants take the default cycle.
_KIND_COLORS = {"unknown": "tab:red", "measured": "tab:green", "known": "tab:blue"}
_CYCLE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
          "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
_DISTURBANCE_SHADE = dict(color="tab:orange", alpha=0.13, linewidth=0)
_CHANGE_LINE = dict(color="tab:purple", linestyle=":", linewidth=1.3)
_LIMIT_LINE = dict(color="0.35", linestyle="--", linewidth=1.0)
_STYLE = {"font.size": 10, "axes.titlesize": 11, "axes.labelsize": 10, "legend.fontsize": 9,
          "xtick.labelsize": 9, "ytick.labelsize": 9, "axes.grid": True, "grid.alpha": 0.3}
# A limit is drawn inside the axes only when that does not stretch the data's own range more than
# this factor; otherwise the curves would be squashed flat (joint 2's +-60 N m limits against a
# few N m of torque) and the limit is named at the axes' edge instead.
_MAX_LIMIT_STRETCH = 1.5
# The detail inset starts this long before the first disturbance, so its onset is in view, and is
# drawn only when the response from there on spans less than this fraction of the full y range.
_DETAIL_LEAD_S = 0.1
_DETAIL_THRESHOLD = 0.25


def run_title(run_metrics: dict, run_dir) -> str:
    """The scenario's name from ``metrics.json`` (a string, or a mapping with ``name``), else the
    run folder's name."""
    scenario = run_metrics.get("scenario")
    if isinstance(scenario, dict):
        scenario = scenario.get("name")
    return str(scenario) if scenario else Path(run_dir).name


def variant_label(name: str) -> str:
    """Legend text of a variant: ``window_2`` reads "window 2 steps"."""
    if name.startswith(WINDOW_PREFIX):
        steps = name[len(WINDOW_PREFIX):]
        return f"window {steps} step" + ("" if steps == "1" else "s")
    return name.replace("_", " ")


def variant_colors(names) -> dict[str, str]:
    """A fixed colour per variant: the disturbance kinds by kind, the rest in cycle order
    (skipping the kinds' colours when kinds are present, so that no two lines share one)."""
    names = list(names)
    kinds = [n for n in names if n in _KIND_COLORS]
    free = [c for c in _CYCLE if not kinds or c not in _KIND_COLORS.values()]
    others = [n for n in names if n not in _KIND_COLORS]
    colors = {n: _KIND_COLORS[n] for n in kinds}
    colors.update({n: free[i % len(free)] for i, n in enumerate(others)})
    return {n: colors[n] for n in names}


def _disturbance_windows(variants: dict) -> list[tuple[float, float]]:
    """Every variant's disturbance windows (s), deduplicated, in time order."""
    windows = set()
    for arrays in variants.values():
        for start, end in np.asarray(arrays.get("disturbance_windows", np.zeros((0, 2))),
                                     dtype=float).reshape(-1, 2):
            windows.add((round(float(start), 9), round(float(end), 9)))
    return sorted(windows)


def _shade_windows(axes, windows) -> list:
    """Shade the windows on every axis; return the one legend handle for them (if any)."""
    for ax in axes:
        for start, end in windows:
            ax.axvspan(start, end, **_DISTURBANCE_SHADE)
    return [Patch(label="disturbance active", **_DISTURBANCE_SHADE)] if windows else []


def _desired_changes(variants: dict) -> list[float]:
    """The times (s) after t = 0 at which any variant's desired posture changes, in order."""
    changes = set()
    for arrays in variants.values():
        for t in np.asarray(arrays.get("desired_times", [0.0]), dtype=float).reshape(-1)[1:]:
            changes.add(round(float(t), 9))
    return sorted(changes)


def _mark_changes(axes, changes) -> list:
    """A dotted line at each change on every axis; the legend handle for them (if any)."""
    for ax in axes:
        for t in changes:
            ax.axvline(t, **_CHANGE_LINE)
    if not changes:
        return []
    return [axes[0].plot([], [], label="desired posture changes", **_CHANGE_LINE)[0]]


def _desired_q(arrays) -> np.ndarray:
    """The desired posture at each sample (N, n): a reaching task's active one, else qd."""
    times = arrays.get("desired_times")
    if times is not None and np.asarray(times).size > 1:
        return metrics.desired_at_samples(arrays["t"], times, arrays["desired_postures"])
    return np.broadcast_to(np.asarray(arrays["qd"], dtype=float),
                           np.atleast_2d(arrays["q"]).shape)


def _set_range_with_limits(ax, data_low, data_high, limit_low, limit_high, unit) -> bool:
    """Fit the y axis to the data and draw the limits as dashed lines where they fit without
    squashing the data (see ``_MAX_LIMIT_STRETCH``); limits left outside are named above the
    axes, where no curve can be hidden by the note. Returns True if a limit line was drawn."""
    span = max(data_high - data_low, 1e-9)
    low, high = data_low, data_high
    drawn, off_scale = [], []
    for limit in (limit_low, limit_high):
        if not np.isfinite(limit):
            continue
        if max(high, limit) - min(low, limit) <= _MAX_LIMIT_STRETCH * span:
            low, high = min(low, limit), max(high, limit)
            drawn.append(limit)
        else:
            off_scale.append(f"{limit:g}")
    margin = 0.08 * (high - low if high > low else 1.0)
    ax.set_ylim(low - margin, high + margin)
    for limit in drawn:
        ax.axhline(limit, **_LIMIT_LINE)
    if off_scale:
        ax.set_title(f"limit{'s' if len(off_scale) > 1 else ''} {', '.join(off_scale)} {unit} "
                     "off scale", loc="right", fontsize=8, color=_LIMIT_LINE["color"],
                     **_title_height(ax))
    return bool(drawn)


def _title_height(ax) -> dict:
    """``set_title``'s ``y``: 1.0 (the top of the axes, where Matplotlib's automatic placement
    puts a title on axes like these) unless the y axis will show an offset text ("1e-5",
    "+2.18e-1" above it), which the automatic placement lifts the title clear of. Placing it
    saves measuring every tick label of the axes and its insets again at drawing time (about
    an eighth of Case 1's two figures). Call it with the axes' y range set."""
    formatter = ax.yaxis.get_major_formatter()
    formatter.set_locs(ax.yaxis.get_majorticklocs())
    return {} if formatter.get_offset() else {"y": 1.0}


def joint_grid(num_joints: int) -> tuple[int, int]:
    """(rows, columns) of the per-joint figures: one column up to four joints, else two,
    filled down the first column first."""
    if num_joints <= _ONE_COLUMN_JOINTS:
        return num_joints, 1
    return math.ceil(num_joints / 2), 2


def _new_figure(rows: int, title: str, columns: int = 1, count: int | None = None
                ) -> tuple[Figure, list]:
    """A figure of ``rows`` x ``columns`` axes sharing their time axis; the first ``count``
    (all by default), taken down each column in turn, are returned and any others hidden."""
    per_row = 2.1 if rows <= 4 else 1.6
    # A fixed layout (margins in inches, set in _finish): constrained layout measures every
    # tick label to place the axes, a large share of a figure's drawing time
    # (docs/performance.md, "Measured for a design choice").
    figure = Figure(figsize=(8.0 if columns == 1 else 13.0, 1.5 + per_row * rows))
    FigureCanvasAgg(figure)
    grid = figure.subplots(rows, columns, sharex=True, squeeze=False)
    ordered = [grid[row, column] for column in range(columns) for row in range(rows)]
    count = len(ordered) if count is None else count
    for spare in ordered[count:]:
        spare.set_visible(False)
    figure.suptitle(title, fontweight="bold")
    return figure, ordered[:count]


def _finish(figure: Figure, axes, handles, t_end: float, path: Path) -> Path:
    # Time is labelled under the lowest axes of each column.
    lowest = {}
    for ax in axes:
        column = ax.get_subplotspec().colspan.start
        if column not in lowest or ax.get_subplotspec().rowspan.start > \
                lowest[column].get_subplotspec().rowspan.start:
            lowest[column] = ax
    for ax in lowest.values():
        ax.set_xlabel("time (s)")
        ax.xaxis.set_tick_params(labelbottom=True)
    axes[-1].set_xlim(0.0, t_end)
    # One legend below all subplots: it never hides a curve, whatever the scenario's shape.
    columns = min(len(handles), 5)
    legend_rows = math.ceil(len(handles) / max(columns, 1))
    figure.legend(handles=handles, loc="lower center", ncol=max(columns, 1), frameon=False,
                  bbox_to_anchor=(0.5, 0.02))
    _fixed_margins(figure, bottom_in=0.62 + 0.25 * legend_rows)
    _save(figure, path, dpi=130)
    return path


# Margins of the fixed layout, inches: room for the y tick labels and label on the left, the
# suptitle on top, the time label and the legend below.
_LEFT_IN, _RIGHT_IN, _TOP_IN, _GAP_IN = 0.8, 0.15, 0.55, 0.42


def _fixed_margins(figure: Figure, bottom_in: float) -> None:
    width, height = figure.get_size_inches()
    rows = figure.axes[0].get_subplotspec().get_gridspec().nrows
    top, bottom = 1 - _TOP_IN / height, bottom_in / height
    # hspace is a fraction of the mean axes height.
    axes_height = ((top - bottom) * height - _GAP_IN * (rows - 1)) / rows
    figure.subplots_adjust(left=_LEFT_IN / width, right=1 - _RIGHT_IN / width, top=top,
                           bottom=bottom, hspace=_GAP_IN / axes_height, wspace=0.18)
    figure.suptitle(figure.get_suptitle(), fontweight="bold", y=1 - 0.12 / height, va="top")


def _save(figure: Figure, path: Path, dpi: int) -> None:
    """PNG at zlib level 1: the default level 6 spends much of the drawing time compressing,
    for files little smaller (docs/performance.md, "Measured for a design choice")."""
    figure.savefig(path, dpi=dpi, pil_kwargs={"compress_level": 1})


def _add_detail_inset(ax, curves, detail_from: float, windows, limits, step: bool) -> None:
    """Magnify the response from ``detail_from`` (s) to the end when, at the full scale that the
    approach from q0 sets, it is too flat to compare variants: the thesis's findings (unknown vs
    known error, earlier counter-torques) live in those few hundredths of a radian or N m.

    ``curves`` are ``(t, y, color)`` per variant, as drawn on ``ax``; ``limits`` are drawn in the
    inset too if they fall in its range (joint 2 resting on its upper limit, for one).
    """
    pieces = [(t, y, color) for t, y, color in curves if np.any(t >= detail_from)]
    if not pieces:
        return
    detail = np.concatenate([y[t >= detail_from] for t, y, _ in pieces])
    low, high = float(detail.min()), float(detail.max())
    full_low, full_high = ax.get_ylim()
    flat = high - low <= 1e-9 * max(1.0, abs(low), abs(high))
    if flat or high - low > _DETAIL_THRESHOLD * (full_high - full_low):
        return  # nothing to magnify, or already readable at full scale
    margin = max(0.12 * (high - low), 1e-3 * max(abs(low), abs(high), 1.0))
    t_end = max(float(t[-1]) for t, _, _ in pieces)
    # The inset goes on the side of the axes away from where the curves run in the detail span.
    level = (0.5 * (low + high) - full_low) / (full_high - full_low)
    # It stays clear of the axes' bottom edge so that its tick labels never meet the main ones.
    bounds = (0.36, 0.15 if level > 0.5 else 0.5, 0.62, 0.42)
    inset = ax.inset_axes(bounds)
    for start, end in windows:
        inset.axvspan(start, end, **_DISTURBANCE_SHADE)
    for t, y, color in pieces:
        inset.plot(t, y, color=color, linewidth=1.2, drawstyle="steps-post" if step else "default")
    for limit in limits:
        if np.isfinite(limit) and low - margin <= limit <= high + margin:
            inset.axhline(limit, **_LIMIT_LINE)
    inset.set_xlim(detail_from, t_end)
    inset.set_ylim(low - margin, high + margin)
    inset.tick_params(labelsize=7)
    inset.grid(True, alpha=0.3)
    inset.set_title(f"detail from {detail_from:g} s", fontsize=7, loc="left", pad=2,
                    **_title_height(inset))
    ax.indicate_inset_zoom(inset, edgecolor="0.4", alpha=0.6)


def _plot_per_joint(variants: dict, title: str, path: Path, quantity: str, unit: str,
                    series, limits, limit_label: str, step: bool) -> Path:
    """The thesis's per-joint layout: one subplot per joint, variants overlaid, disturbance
    windows shaded, limits dashed, and a detail inset where the disturbance response is small.

    ``series(arrays, joint)`` gives a variant's curve, ``limits(arrays, joint)`` its
    ``(lower, upper)`` in the same units; ``step`` draws a zero-order hold.
    """
    first = next(iter(variants.values()))
    num_joints = np.atleast_2d(first["q"]).shape[1]
    colors = variant_colors(variants)
    windows = _disturbance_windows(variants)
    rows, columns = joint_grid(num_joints)
    figure, axes = _new_figure(rows, f"{title}: joint {quantity}", columns, num_joints)
    shade = _shade_windows(axes, windows) + _mark_changes(axes, _desired_changes(variants))
    detail_from = max(0.0, windows[0][0] - _DETAIL_LEAD_S) if windows else None
    t_end, any_limit = 0.0, False
    for joint, ax in enumerate(axes):
        curves = [(arrays["t"], series(arrays, joint), colors[name])
                  for name, arrays in variants.items()]
        for (t, y, color), name in zip(curves, variants):
            ax.plot(t, y, color=color, linewidth=1.4, label=variant_label(name),
                    drawstyle="steps-post" if step else "default")
            t_end = max(t_end, float(t[-1]))
        ax.axhline(0.0, color="black", linewidth=0.6)
        joint_limits = limits(first, joint)
        any_limit |= _set_range_with_limits(ax, min(float(y.min()) for _, y, _ in curves),
                                            max(float(y.max()) for _, y, _ in curves),
                                            *joint_limits, unit)
        ax.set_ylabel(f"joint {joint + 1} {quantity} ({unit})")
        if detail_from is not None:
            _add_detail_inset(ax, curves, detail_from, windows, joint_limits, step)
    handles, labels = axes[0].get_legend_handles_labels()
    handles = [h for h, label in zip(handles, labels)
               if label in {variant_label(n) for n in variants}] + shade
    if any_limit:
        handles.append(axes[0].plot([], [], label=limit_label,
                                    **_LIMIT_LINE)[0])
    return _finish(figure, axes, handles, t_end, path)


def plot_angle_error(variants: dict, title: str, path: Path) -> Path:
    """Joint-angle error q - qd (rad) per joint, variants overlaid (Figures 9, 11, 13, 17, 19).
    The joint limits, as errors, are dashed where they bound the motion, as joint 2's upper
    limit does when qd2 = 0 lies beyond it; not when the desired posture changes over the run
    or between variants, where no one line is the limit."""
    postures = [np.asarray(arrays["qd"], dtype=float) for arrays in variants.values()]
    moving = bool(_desired_changes(variants)) or any(
        not np.array_equal(p, postures[0]) for p in postures)

    def limits(arrays, joint):
        if moving:
            # As errors the limits move with each change of the desired posture, and differ
            # between variants of different desired postures: not drawn.
            return (np.nan, np.nan)
        return tuple(float(arrays[key][joint] - arrays["qd"][joint]) if key in arrays
                     else np.nan for key in ("q_lower", "q_upper"))

    return _plot_per_joint(variants, title, path, "angle error", "rad",
                           lambda arrays, joint: (arrays["q"][:, joint]
                                                  - _desired_q(arrays)[:, joint]),
                           limits, "joint limit", step=False)


def plot_torque(variants: dict, title: str, path: Path) -> Path:
    """Joint torque (N m) per joint as the zero-order hold it is, variants overlaid, torque
    limits dashed (Figures 10, 12, 14, 18, 20)."""
    return _plot_per_joint(variants, title, path, "torque", "N m",
                           lambda arrays, joint: arrays["tau"][:, joint],
                           lambda arrays, joint: (float(arrays["tau_lower"][joint]),
                                                  float(arrays["tau_upper"][joint])),
                           "torque limit", step=True)


def plot_cumulative_sq(variants: dict, title: str, path: Path) -> Path:
    """The running sums of squares over time (Figures 15-16), variants overlaid."""
    colors = variant_colors(variants)
    figure, axes = _new_figure(2, f"{title}: cumulative sums of squares")
    shade = _shade_windows(axes, _disturbance_windows(variants))
    t_end = 0.0
    for name, arrays in variants.items():
        t = arrays["t"]
        style = dict(color=colors[name], linewidth=1.5, label=variant_label(name))
        axes[0].plot(t, metrics.cumulative_sq_angle_error(t, arrays["q"], _desired_q(arrays)),
                     **style)
        axes[1].plot(t, metrics.cumulative_sq_torque(t, arrays["tau"]), **style)
        t_end = max(t_end, float(t[-1]))
    axes[0].set_ylabel("∫ Σ (q − qd)² dt (rad² s)")
    axes[1].set_ylabel("∫ Σ τ² dt (N² m² s)")
    for ax in axes:
        ax.set_ylim(bottom=0.0)
    axes[0].set_title("sum of squared joint-angle errors", loc="left", **_title_height(axes[0]))
    axes[1].set_title("sum of squared joint torques", loc="left", **_title_height(axes[1]))
    handles = [h for h in axes[0].get_lines() if not h.get_label().startswith("_")]
    return _finish(figure, axes, handles + shade, t_end, path)


def plot_disturbance_estimate(variants: dict, title: str, path: Path) -> Path:
    """The observer's estimate of the external joint torque (solid) against the torque the
    pushes really put on each joint (dashed), per joint, for the variants that have one."""
    observed = {name: arrays for name, arrays in variants.items()
                if "disturbance_estimate" in arrays}
    colors = variant_colors(variants)
    n = next(iter(observed.values()))["q"].shape[1]
    rows, columns = joint_grid(n)
    figure, axes = _new_figure(rows, f"{title}: external joint torque, estimated and true",
                               columns=columns, count=n)
    shade = _shade_windows(axes, _disturbance_windows(variants))
    t_end = 0.0
    for name, arrays in observed.items():
        t = arrays["t"]
        for joint, ax in enumerate(axes):
            ax.plot(t, arrays["external_torque"][:, joint], color=colors[name], linewidth=1.0,
                    linestyle="--", label="_true")
            ax.plot(t, arrays["disturbance_estimate"][:, joint], color=colors[name],
                    linewidth=1.5, label=f"{variant_label(name)}: estimate")
        t_end = max(t_end, float(t[-1]))
    for joint, ax in enumerate(axes):
        ax.set_ylabel(f"joint {joint + 1} (N m)")
    # One legend entry for every dashed curve: the true external torque.
    axes[0].plot([], [], color="0.3", linestyle="--", linewidth=1.0,
                 label="true (J^T F of the pushes)")
    handles = [h for h in axes[0].get_lines() if not h.get_label().startswith("_")]
    return _finish(figure, axes, handles + shade, t_end, path)


def _muscle_figure(variants: dict, heading: str):
    """The variants whose muscles tire, their colours, the joint count and a per-joint figure
    with the disturbance windows shaded: what both muscle figures start from."""
    tiring = {name: arrays for name, arrays in variants.items() if "capacity" in arrays}
    n = next(iter(tiring.values()))["q"].shape[1]
    rows, columns = joint_grid(n)
    figure, axes = _new_figure(rows, heading, columns=columns, count=n)
    shade = _shade_windows(axes, _disturbance_windows(variants))
    return tiring, variant_colors(variants), n, figure, axes, shade


def plot_capacity(variants: dict, title: str, path: Path) -> Path:
    """The muscles' residual capacity per joint (solid: the positive-torque pool, dashed: the
    negative one), for the variants whose muscles tire."""
    tiring, colors, n, figure, axes, shade = _muscle_figure(
        variants, f"{title}: residual capacity of the muscles")
    t_end = 0.0
    for name, arrays in tiring.items():
        t, capacity = arrays["t"], arrays["capacity"]
        for joint, ax in enumerate(axes):
            ax.plot(t, capacity[:, joint], color=colors[name], linewidth=1.5,
                    label=variant_label(name))
            ax.plot(t, capacity[:, n + joint], color=colors[name], linewidth=1.0,
                    linestyle="--", label="_negative")
        t_end = max(t_end, float(t[-1]))
    for joint, ax in enumerate(axes):
        ax.set_ylabel(f"joint {joint + 1} (1 - MF)")
        ax.set_ylim(0.0, 1.05)
    axes[0].plot([], [], color="0.3", linestyle="--", linewidth=1.0, label="negative torque")
    handles = [h for h in axes[0].get_lines() if not h.get_label().startswith("_")]
    return _finish(figure, axes, handles + shade, t_end, path)


def plot_strength_use(variants: dict, title: str, path: Path) -> Path:
    """The demanded torque (solid) against the torque the muscles can give in its direction,
    the fresh strength times the residual capacity (dashed, as a band +-), per joint."""
    tiring, colors, n, figure, axes, shade = _muscle_figure(
        variants, f"{title}: demanded and available torque")
    t_end = 0.0
    for name, arrays in tiring.items():
        t, capacity = arrays["t"], arrays["capacity"]
        upper = arrays["strength_upper"] * capacity[:, :n]
        lower = arrays["strength_lower"] * capacity[:, n:]
        for joint, ax in enumerate(axes):
            ax.plot(t, arrays["tau"][:, joint], color=colors[name], linewidth=1.5,
                    label=variant_label(name))
            ax.plot(t, upper[:, joint], color=colors[name], linewidth=1.0, linestyle="--",
                    label="_upper")
            ax.plot(t, lower[:, joint], color=colors[name], linewidth=1.0, linestyle="--",
                    label="_lower")
        t_end = max(t_end, float(t[-1]))
    for joint, ax in enumerate(axes):
        ax.set_ylabel(f"joint {joint + 1} (N m)")
    axes[0].plot([], [], color="0.3", linestyle="--", linewidth=1.0, label="available")
    handles = [h for h in axes[0].get_lines() if not h.get_label().startswith("_")]
    return _finish(figure, axes, handles + shade, t_end, path)


def _hand_targets(arrays) -> np.ndarray:
    """The hand target active at each sample (N, 3)."""
    return metrics.desired_at_samples(arrays["t"], arrays["desired_times"],
                                      arrays["desired_targets"])


def plot_hand_error(variants: dict, title: str, path: Path) -> Path:
    """The hand's distance from its target (m) over time, variants overlaid, each change of
    target marked."""
    colors = variant_colors(variants)
    figure, axes = _new_figure(1, f"{title}: hand distance from the target")
    handles = _shade_windows(axes, _disturbance_windows(variants))
    handles += _mark_changes(axes, _desired_changes(variants))
    t_end = 0.0
    for name, arrays in variants.items():
        t = arrays["t"]
        error = metrics.hand_position_error(arrays["hand"], _hand_targets(arrays))
        axes[0].plot(t, error, color=colors[name], linewidth=1.4, label=variant_label(name))
        t_end = max(t_end, float(t[-1]))
    axes[0].set_ylabel("|hand − target| (m)")
    axes[0].set_ylim(bottom=0.0)
    lines = [h for h in axes[0].get_lines() if not h.get_label().startswith("_")
             and h.get_label() != "desired posture changes"]
    return _finish(figure, axes, lines + handles, t_end, path)


def plot_hand_path(variants: dict, title: str, path: Path) -> Path:
    """The hand's path in the world x-y plane, variants overlaid, the start a circle and each
    target a cross numbered in the order it becomes active."""
    colors = variant_colors(variants)
    figure = Figure(figsize=(6.5, 6.5), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    figure.suptitle(f"{title}: hand path (x-y)", fontweight="bold")
    marked = set()
    for name, arrays in variants.items():
        hand = np.asarray(arrays["hand"], dtype=float)
        ax.plot(hand[:, 0], hand[:, 1], color=colors[name], linewidth=1.4,
                label=variant_label(name))
        ax.plot(hand[0, 0], hand[0, 1], "o", color=colors[name], markersize=5)
        for k, target in enumerate(np.asarray(arrays["desired_targets"], dtype=float)):
            key = (k, round(target[0], 6), round(target[1], 6))
            if key in marked:
                continue
            marked.add(key)
            ax.plot(target[0], target[1], "x", color="black", markersize=9, mew=2)
            ax.annotate(f"{k + 1}", (target[0], target[1]), textcoords="offset points",
                        xytext=(6, 6), fontsize=9)
    ax.plot([], [], "x", color="black", markersize=9, mew=2, label="targets, in turn")
    ax.plot([], [], "o", color="0.3", markersize=5, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    figure.legend(loc="outside lower center", ncol=4, frameon=False)
    _save(figure, path, dpi=130)
    return path


def _has_targets(saved) -> bool:
    """Whether the run's scenario (any variant) gives hand targets and saved the hand arrays."""
    if saved.scenario is None:
        return False
    if not all("hand" in arrays and "desired_targets" in arrays
               for arrays in saved.variants.values()):
        return False
    return any(saved.variant_scenario(name).get("desired") for name in saved.variants)


def plot_run(run_dir, cumulative: bool | None = None) -> list[Path]:
    """Draw a run's figures into ``run_dir`` from its saved files and return their paths, the
    figures that answer the scenario's question first: with hand targets, the hand's error and
    path; with fatigue, the capacity and the strength used; then the joint angles and torques.

    ``cumulative`` adds ``cumulative_sq.png``; by default it is drawn when the variants are
    window sizes (names starting ``window_``), as in the thesis's Case 4.
    """
    run_dir = Path(run_dir)
    saved = load_run_to_draw(run_dir)
    variants, run_metrics = saved.variants, saved.metrics
    if not variants:
        raise ValueError(f"{run_dir / TIMESERIES_FILE}: holds no variant arrays")
    title = run_title(run_metrics, run_dir)
    if cumulative is None:
        cumulative = all(name.startswith(WINDOW_PREFIX) for name in variants)
    with rc_context(_STYLE):
        paths = []
        if _has_targets(saved):
            # The question such a scenario asks is whether the hand gets there: asked first.
            paths += [plot_hand_error(variants, title, run_dir / "hand_error.png"),
                      plot_hand_path(variants, title, run_dir / "hand_path.png")]
        if any("capacity" in arrays for arrays in variants.values()):
            # With tiring muscles the question is for how long the body holds: asked next.
            paths += [plot_capacity(variants, title, run_dir / "capacity.png"),
                      plot_strength_use(variants, title, run_dir / "strength_use.png")]
        paths += [plot_angle_error(variants, title, run_dir / "angle_error.png"),
                  plot_torque(variants, title, run_dir / "torque.png")]
        if cumulative:
            paths.append(plot_cumulative_sq(variants, title, run_dir / "cumulative_sq.png"))
        if any("disturbance_estimate" in arrays for arrays in variants.values()):
            paths.append(plot_disturbance_estimate(variants, title,
                                                   run_dir / "disturbance_estimate.png"))
    return paths


def _sweep_number(text: str) -> float | None:
    """A swept value of results.csv as a number: ``2.5``, or a one-element list ``[0.1]``."""
    text = text.strip()
    if text.startswith("[") and text.endswith("]") and "," not in text:
        text = text[1:-1]
    try:
        return float(text)
    except ValueError:
        return None


def key_label(path: str) -> str:
    """Axis text of a swept key path, in words with its unit from the schema's notes
    (:func:`limb_mpc.scenarios.reference.field_doc`, the fields' own documentation):
    ``disturbances[0].magnitude`` reads
    "disturbance 1: magnitude (N)", ``arm.mass[2]`` "arm: mass, link 3 (kg)"; a key the notes
    do not describe is its own path."""
    import re

    from limb_mpc.scenarios.reference import SECTIONS, field_doc

    general = re.sub(r"\[\d+\]", "[i]", path)
    for _, prefix, holder, _ in sorted(SECTIONS, key=lambda section: -len(section[1])):
        if not general.startswith(prefix):
            continue
        rest = general[len(prefix):]
        name, _, index = rest.partition("[i]")
        if "." in name or index:  # a deeper key, or a list of lists (arm.com[0][1])
            continue
        notes = field_doc(holder, name)
        if notes is None:
            continue
        indices = [int(k) for k in re.findall(r"\[(\d+)\]", path)]
        owner = prefix.rstrip(".")
        if owner.endswith("[i]"):  # a list of records: disturbances[0] is disturbance 1
            plural = owner[:-3]
            singular = plural[:-2] if plural.endswith("ches") else plural.removesuffix("s")
            owner = f"{singular} {indices.pop(0) + 1}"
        owner = owner.replace("_", " ").replace(".", " ")
        words = name.replace("_", " ")
        if index == "" and "[i]" in rest:
            words += f", {'joint' if holder.__name__ == 'MpcSettings' else 'link'} "\
                     f"{indices[-1] + 1}"
        unit = f" ({notes[0]})" if notes[0] else ""
        return f"{owner}: {words}{unit}" if owner else f"{words}{unit}"
    return path


def plot_sweep(sweep_dir, rows: list[dict], varied_keys: list[str], grid_keys: list[str],
               fixed_keys: list[str] = (), scenario: str = "") -> list[Path]:
    """Draw a sweep's figures into ``sweep_dir`` from its ``results.csv`` rows (dictionaries of
    text) and return their paths: per scalar metric, ``sweep_<metric>.png`` with one panel per
    varied key, the metric against the key's value, one line per variant (the mean over the
    other keys; each random sample a dot; ``fixed_keys``, swept over one value, are no metric);
    and with exactly two grid keys,
    ``sweep_<metric>_map.png``, a heat map of the metric over them per variant. Rows that
    failed are left out. Axes are labelled in words with units (:func:`key_label`,
    :func:`limb_mpc.diagrams.metrics.metric_label`), and titled by the metric and the swept
    ``scenario``."""
    import re

    sweep_dir = Path(sweep_dir)
    rows = [row for row in rows if row.get("status") != "failed"]
    if not rows or not varied_keys:
        return []
    lead = {"point", "index", "variant", "status", "error", *varied_keys, *fixed_keys}
    scalars = [column for column in rows[0] if column not in lead
               and not re.search(r"_j\d+$", column)
               and any(_sweep_number(row[column] or "x") is not None for row in rows)]
    variants = list(dict.fromkeys(row["variant"] for row in rows))
    colors = variant_colors(variants)
    paths = []
    with rc_context(_STYLE):
        for metric in scalars:
            figure = Figure(figsize=(4.2 * len(varied_keys), 3.6), layout="constrained")
            FigureCanvasAgg(figure)
            for k, key in enumerate(varied_keys):
                ax = figure.add_subplot(1, len(varied_keys), k + 1)
                for variant in variants:
                    pairs = [(_sweep_number(row[key]), _sweep_number(row[metric] or "x"))
                             for row in rows if row["variant"] == variant]
                    pairs = [(x, y) for x, y in pairs if x is not None and y is not None]
                    if not pairs:
                        continue
                    if key in grid_keys:
                        xs = sorted({x for x, _ in pairs})
                        ys = [np.mean([y for x2, y in pairs if x2 == x]) for x in xs]
                        ax.plot(xs, ys, marker="o", color=colors[variant],
                                label=variant_label(variant))
                    else:
                        ax.scatter(*zip(*pairs), s=12, color=colors[variant],
                                   label=variant_label(variant))
                ax.set_xlabel(key_label(key))
                ax.set_ylabel(metrics.metric_label(metric))
                ax.grid(True, alpha=0.3)
            figure.axes[0].legend()
            figure.suptitle(_sweep_title(metric, scenario))
            path = sweep_dir / f"sweep_{metric}.png"
            _save(figure, path, dpi=110)
            paths.append(path)
            if len(grid_keys) == 2:
                paths.append(_sweep_map(sweep_dir, rows, metric, grid_keys, variants,
                                        scenario))
    return paths


def _sweep_title(metric: str, scenario: str) -> str:
    words = metrics.METRIC_NOTES.get(metric, (metric,))[0]
    return f"{scenario}: {words}" if scenario else words


def _sweep_map(sweep_dir: Path, rows, metric: str, keys: list[str], variants,
               scenario: str = "") -> Path:
    first, second = ([v for v in dict.fromkeys(row[key] for row in rows)] for key in keys)
    figure = Figure(figsize=(4.2 * len(variants), 3.6), layout="constrained")
    FigureCanvasAgg(figure)
    for k, variant in enumerate(variants):
        grid = np.full((len(second), len(first)), np.nan)
        for i, y_value in enumerate(second):
            for j, x_value in enumerate(first):
                values = [_sweep_number(row[metric] or "x") for row in rows
                          if row["variant"] == variant and row[keys[0]] == x_value
                          and row[keys[1]] == y_value]
                values = [v for v in values if v is not None]
                if values:
                    grid[i, j] = np.mean(values)
        ax = figure.add_subplot(1, len(variants), k + 1)
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(first)), first)
        ax.set_yticks(range(len(second)), second)
        ax.set_xlabel(key_label(keys[0]))
        ax.set_ylabel(key_label(keys[1]))
        ax.set_title(variant_label(variant))
        figure.colorbar(image, ax=ax, label=metrics.metric_label(metric))
    figure.suptitle(_sweep_title(metric, scenario))
    path = sweep_dir / f"sweep_{metric}_map.png"
    _save(figure, path, dpi=110)
    return path

