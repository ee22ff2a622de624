"""Regenerate docs/reproduction.md: run every bundled scenario, check each thesis finding.

    python docs/make_reproduction.py [--runs DIR] [--reuse]

Each scenario is run as ``limb-mpc run`` would (into ``runs/<name>`` by default); its figures
are copied to ``docs/figures/<name>/``; the findings of thesis chapter 4 (section 4.2) are
measured from the saved ``timeseries.npz`` and written with the numbers. ``--reuse`` reads
existing run folders instead of running again.
"""

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from limb_mpc.diagrams.run_folder import METRICS_FILE, load_run  # noqa: E402
from limb_mpc.diagrams.simulation import simulate  # noqa: E402
from limb_mpc.scenarios import bundled_scenarios  # noqa: E402
from limb_mpc.diagrams.runner import run_scenario  # noqa: E402
from limb_mpc.scenarios.loading import load_scenario  # noqa: E402

DOCS = ROOT / "docs"
SCENARIOS = ["case1", "case2", "case3", "case4", "case5_velocity_weight",
             "case5_torque_weight", "push17n"]


def load(run_dir: Path) -> tuple[dict, dict]:
    """A run folder's arrays per variant and its metrics."""
    saved = load_run(run_dir)
    return saved.variants, saved.metrics


def reachable(v: dict) -> np.ndarray:
    """The desired posture clipped to the joint limits: where the controller can take the arm."""
    return np.clip(v["qd"], v["q_lower"], v["q_upper"])


def integral_sq_error(v: dict, start: float, end: float | None = None) -> float:
    """Integral over [start, end] of the summed squared error from the reachable posture."""
    t = v["t"]
    inside = (t >= start) & (t <= (t[-1] if end is None else end))
    error = v["q"][inside] - reachable(v)
    return float(np.trapezoid(np.sum(error ** 2, axis=1), t[inside]))


def integral_sq_torque(v: dict) -> float:
    return float(np.trapezoid(np.sum(v["tau"] ** 2, axis=1), v["t"]))


def undisturbed_torque(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The same scenario with no disturbance: the reference a counter-torque is measured from."""
    _, _, variants = load_scenario(name, sets=[("disturbances", [])])
    s = variants[0][1]
    result = simulate(s.plant(), s.initial_q, s.initial_v, s.desired_q, s.duration,
                      settings=s.controller, simulator_config=s.simulator,
                      log_period=s.log_period)
    return result.t, result.tau


def counter_torque(v: dict, reference: np.ndarray, onset: float, dt: float = 0.05) -> dict:
    """When and how hard a variant's torque departs from the undisturbed one around an onset:
    the first departure above 0.05 N m, the departure held over the first update interval after
    onset (the counter-torque in place as the push arrives), and the peak over the transient."""
    t = v["t"]
    departure = np.max(np.abs(v["tau"] - reference), axis=1)
    moved = np.flatnonzero((departure > 0.05) & (t >= onset - 0.3))
    around = (t >= onset - 0.3) & (t <= onset + 0.5)
    arriving = (t >= onset) & (t < onset + dt - 1e-9)
    return {"first_departure_s": round(float(t[moved[0]]), 6) if moved.size else None,
            "at_onset_Nm": float(np.max(departure[arriving])),
            "peak_departure_Nm": float(np.max(departure[around]))}


def fmt(x, digits: int = 3) -> str:
    if x is None:
        return "never"
    if isinstance(x, (list, tuple, np.ndarray)):
        return "[" + ", ".join(fmt(float(y), digits) for y in x) + "]"
    return f"{x:.{digits}g}"


def velocity_reversals(v: dict, start: float, end: float, joint: int = 0) -> int:
    """Sign changes of a joint's speed in [start, end] while it moves faster than 1e-3 rad/s."""
    t, speed = v["t"], v["v"][:, joint]
    moving = speed[(t >= start) & (t <= end) & (np.abs(speed) > 1e-3)]
    return int(np.sum(np.diff(np.sign(moving)) != 0))


def table(header: list[str], rows: list[list]) -> str:
    def cell(x):
        if x is None:
            return "never"
        if isinstance(x, float):
            return f"{x:.4g}"
        return str(x)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def figures(name: str, run_dir: Path) -> str:
    target = DOCS / "figures" / name
    target.mkdir(parents=True, exist_ok=True)
    out = []
    for png in sorted(run_dir.glob("*.png")):
        shutil.copy2(png, target / png.name)
        out.append(f"![{name} {png.stem}](figures/{name}/{png.name})")
    return "\n\n".join(out)


def verdict(holds: bool) -> str:
    return "**holds**" if holds else "**does not hold**"


def disturbance_cases(name: str, variants: dict, metrics: dict) -> tuple[str, dict]:
    """Cases 1-3: unknown vs measured vs known."""
    windows = variants["unknown"]["disturbance_windows"]
    onset = float(windows[:, 0].min())
    ref_t, ref_tau = undisturbed_torque(name)
    rows, found = [], {}
    for kind in [k for k in ("unknown", "estimated", "measured", "known") if k in variants]:
        v = variants[kind]
        assert np.allclose(v["t"], ref_t)
        error = integral_sq_error(v, onset)
        reaction = counter_torque(v, ref_tau, onset)
        rows.append([kind, error, float(np.abs(v["q"][v["t"] >= onset] - reachable(v)).max()),
                     reaction["first_departure_s"], reaction["at_onset_Nm"],
                     reaction["peak_departure_Nm"], metrics["variants"][kind]["solver_failures"]])
        found[kind] = dict(error=error, **reaction)
    text = table(["variant", f"∫Σ(q - q_reach)² dt from {onset} s (rad² s)",
                  "max abs(q - q_reach) after onset (rad)", "torque departs at (s)",
                  "counter-torque over the first 0.05 s of the push (N m)",
                  "peak torque departure, onset -0.3/+0.5 s (N m)", "solver failures"], rows)
    return text, found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=ROOT / "runs")
    parser.add_argument("--reuse", action="store_true")
    args = parser.parse_args()
    bundled = bundled_scenarios()
    data = {}
    for name in SCENARIOS:
        run_dir = args.runs / name
        if not (args.reuse and (run_dir / METRICS_FILE).exists()):
            print(f"running {name} ...", file=sys.stderr)
            run_scenario(bundled[name], out=run_dir)
        data[name] = (run_dir, *load(run_dir))

    sections = []
    checks = []  # (case, finding, holds)

    # ---------------------------------------------------------------- Case 1
    run_dir, variants, metrics = data["case1"]
    text, found = disturbance_cases("case1", variants, metrics)
    unknown_worst = found["unknown"]["error"] > max(found["measured"]["error"],
                                                    found["known"]["error"])
    known_first = (found["known"]["first_departure_s"] is not None
                   and found["known"]["first_departure_s"] < 0.4
                   and all(found[k]["first_departure_s"] is None
                           or found[k]["first_departure_s"] >= 0.4 for k in ("unknown",
                                                                             "measured")))
    known_largest = found["known"]["at_onset_Nm"] >= max(
        found["unknown"]["at_onset_Nm"], found["measured"]["at_onset_Nm"])
    peak_largest = max(found, key=lambda kind: found[kind]["peak_departure_Nm"])
    checks += [("Case 1", "unknown leaves the largest angle error", unknown_worst),
               ("Case 1", "known draws counter-torque earlier (before onset)", known_first),
               ("Case 1", "known draws the largest counter-torque as the push arrives",
                known_largest)]
    sections.append(f"""## Case 1: constant 4 N push at the elbow, 0.4-4.5 s

Thesis (Figures 9-10): the unknown push leaves larger joint-angle errors than the measured and
known ones; the known push draws larger counter-torques, earlier.

{text}

Errors are measured from the *reachable* posture (qd clipped to the joint limits: joint 2 held
at its upper limit -0.218 rad), since qd2 = 0 lies outside joint 2's range and every variant
carries that same 0.218 rad offset. Torque departure is from the same scenario run without
the push.

* Unknown leaves the largest error: {verdict(unknown_worst)}, by a factor
  {fmt(found['unknown']['error'] / max(found['measured']['error'], found['known']['error']))}
  over the worse of measured and known. The unknown push is seen only through the state it has
  already moved, and the controller has no integral action, so an offset remains for as long as
  the push lasts (final offsets, unknown: {fmt(variants['unknown']['q'][variants['unknown']['t'] <= 4.5][-1] - reachable(variants['unknown']))} rad).
* Known reacts earlier: {verdict(known_first)}: its torque departs from the undisturbed one at
  {fmt(found['known']['first_departure_s'])} s, before the 0.4 s onset (the 0.1 s window
  previews the push), measured at {fmt(found['measured']['first_departure_s'])} s (the first
  update after onset), unknown at {fmt(found['unknown']['first_departure_s'])} s (once the state
  has moved).
* Known has the largest counter-torque in place as the push arrives: {verdict(known_largest)}
  ({fmt(found['known']['at_onset_Nm'])} / {fmt(found['measured']['at_onset_Nm'])} /
  {fmt(found['unknown']['at_onset_Nm'])} N m known / measured / unknown over the first 0.05 s).
  Over the whole transient the largest departure is {peak_largest}'s: the unknown controller
  corrects an error that has already built up. Once the push is steady, every variant holds
  the same gravity-minus-push torque.

{figures("case1", run_dir)}
""")

    # ---------------------------------------------------------------- Case 2
    case1_unknown_error = found["unknown"]["error"]
    run_dir, variants, metrics = data["case2"]
    text, found = disturbance_cases("case2", variants, metrics)
    difference = float(np.abs(variants["measured"]["q"] - variants["unknown"]["q"]).max())
    same = difference < 1e-9
    unknown_worst = found["unknown"]["error"] > found["known"]["error"]
    checks += [("Case 2", "unknown leaves larger errors than known", unknown_worst),
               ("Case 2", "measured differs from unknown (the controller senses the vibration)",
                not same)]
    sections.append(f"""## Case 2: 10 Hz sinusoidal 4 N push, 0.4-4.5 s

Thesis (Figures 11-12): as Case 1; the unknown vibration gives large deviations, the controller
adapting to known and measured ones with large counter-torques.

{text}

* A 10 Hz force sampled every 0.05 s is sampled at exactly twice its frequency (the Nyquist
  rate). With phase 0, `4 sin(2 pi 10 t)` is zero at every update instant, so the **measured**
  controller reads 0 N (to round-off: sin(pi k) ~ 1e-16 k) at every update and behaves like the
  unknown one: the largest difference between their joint angles is {fmt(difference)} rad. The thesis's measured response to Case 2 cannot be reproduced
  by a controller that samples the force at its update instants; this is a property of the
  thesis's own setup, not of this implementation.
* The **known** controller previews each step's mean force (`known_force_sampling: mean`), which
  alternates +-2M/pi = +-2.55 N step by step, so it does respond; previewing the point value
  at each step start (`point`) would again see nothing.
* The vibration's mean over a 0.1 s window is zero and the limb filters 10 Hz heavily: the
  unknown error from the reachable posture is {fmt(found['unknown']['error'])} rad² s, against
  {fmt(case1_unknown_error)} for Case 1's constant push of the same amplitude. Unknown leaves a
  larger error than known: {verdict(unknown_worst)}, but by only
  {fmt(100 * (found['unknown']['error'] / found['known']['error'] - 1))}%.

{figures("case2", run_dir)}
""")

    # ---------------------------------------------------------------- Case 3
    run_dir, variants, metrics = data["case3"]
    text, found = disturbance_cases("case3", variants, metrics)
    known_min = found["known"]["error"] <= min(found["unknown"]["error"],
                                               found["measured"]["error"])
    checks.append(("Case 3", "known shows the minimum deviation", known_min))
    sections.append(f"""## Case 3: two 4 N pushes, 0.3-1.0 s and 1.3-2.0 s

Thesis (Figures 13-14): the known disturbance shows steady stability with minimum deviation
from the desired angles, before and after the arm settles.

{text}

* Known gives the minimum deviation: {verdict(known_min)}. Known and measured are within
  {fmt(100 * abs(found['known']['error'] / found['measured']['error'] - 1), 2)}% of each other
  and both {fmt(found['unknown']['error'] / max(found['known']['error'], found['measured']['error']), 2)}
  times below unknown: a constant push is fully described by its current value, so sensing it
  at onset is nearly as good as knowing it ahead; the known controller's extra is the 0.1 s
  preview, which buys an earlier counter-torque, not a smaller steady deviation.

{figures("case3", run_dir)}
""")

    # ---------------------------------------------------------------- Case 4
    run_dir, variants, metrics = data["case4"]
    rows = []
    for name in ("window_1", "window_2", "window_3"):
        v = variants[name]
        rows.append([name, integral_sq_error(v, 0.0), integral_sq_torque(v),
                     float(np.abs(v["tau"]).max()), metrics["variants"][name]["settling_time"]])
    torque_falls = rows[0][2] > rows[1][2] > rows[2][2]
    checks.append(("Case 4", "a longer window gives lower torques", torque_falls))
    sections.append(f"""## Case 4: windows of 1, 2 and 3 steps, no disturbance

Thesis (Figures 15-16): a longer window gives the controller more time, so it answers with
lower torques.

{table(["variant", "∫Σ(q - q_reach)² dt (rad² s)", "∫Σ tau² dt (N² m² s)",
        "peak abs(tau) (N m)", "settling time (s)"], rows)}

* Lower torques with a longer window: {verdict(torque_falls)} (∫Σtau² {fmt(rows[0][2])} →
  {fmt(rows[1][2])} → {fmt(rows[2][2])} N² m² s, peak {fmt(rows[0][3])} → {fmt(rows[1][3])} →
  {fmt(rows[2][3])} N m). The angle error integrated over the run goes
  {fmt(rows[0][1])} → {fmt(rows[1][1])} → {fmt(rows[2][1])} rad² s: the 3-step window,
  planning further ahead with one held torque, approaches more gently.

{figures("case4", run_dir)}
""")

    # ---------------------------------------------------------------- Case 5a
    run_dir, variants, metrics = data["case5_velocity_weight"]
    rows = []
    for name in ("w2_10", "w2_20", "w2_40"):
        v = variants[name]
        rows.append([name, 3282.806 / float(name.split("_")[1]), integral_sq_error(v, 0.0),
                     metrics["variants"][name]["rms_angle_error"][0]])
    error_grows = rows[0][2] < rows[1][2] < rows[2][2]
    checks.append(("Case 5", "a lower W1/W2 ratio gives larger angle errors", error_grows))
    sections.append(f"""## Case 5a: W1/W2 = 328, 164, 82 under the known Case 1 push

Thesis (Figures 17-18, Table 7): a lower W1/W2 ratio gives larger joint-angle errors.

{table(["variant", "W1/W2", "∫Σ(q - q_reach)² dt (rad² s)", "RMS error joint 1 (rad)"], rows)}

* Larger errors as W1/W2 falls: {verdict(error_grows)}. Penalising speed more slows the approach.

{figures("case5_velocity_weight", run_dir)}
""")

    # ---------------------------------------------------------------- Case 5b
    run_dir, variants, metrics = data["case5_torque_weight"]
    rows = []
    for name in ("w3_0.01", "w3_0.1", "w3_0.5"):
        v = variants[name]
        rows.append([name, 3282.806 / float(name.split("_")[1]), integral_sq_error(v, 0.4),
                     velocity_reversals(v, 1.0, 4.5), float(v["q"][v["t"] <= 4.5][-1, 0]),
                     metrics["variants"][name]["settling_time"]])
    heavy = rows[2]
    oscillates = heavy[3] >= 3
    checks.append(("Case 5", "a heavier torque penalty makes the arm oscillate and fail to "
                   "settle under the unknown push", oscillates))
    sections.append(f"""## Case 5b: W1/W3 = 328200, 32820, 6564 under the unknown Case 1 push

Thesis (Figures 19-20, Table 8): with a heavier torque penalty the system becomes oscillatory
and does not stabilise under the unknown disturbance.

{table(["variant", "W1/W3", "∫Σ(q - q_reach)² dt from 0.4 s (rad² s)",
        "joint 1 speed reversals 1-4.5 s", "joint 1 angle at 4.5 s (rad)",
        "settling time (s)"], rows)}

* Oscillation and failure to settle: {verdict(oscillates)}. The heavier penalty makes the
  response slower and leaves a larger offset under the push (joint 1 at {fmt(heavy[4])} rad at
  4.5 s, against {fmt(rows[1][4])} rad with W3 = 0.1: the controller trades angle error for
  less torque), but the loop is well damped: joint 1's speed reverses {heavy[3]} times between 1
  and 4.5 s. (The settling times near 4.7 s are the return after the push ends at 4.5 s.) The
  thesis does not give its solver settings beyond finite-difference gradients in SNOPT, so its
  oscillation cannot be traced further here.

{figures("case5_torque_weight", run_dir)}
""")

    # ---------------------------------------------------------------- push17n
    run_dir, variants, metrics = data["push17n"]
    name, v = "unknown", variants["unknown"]
    m = metrics["variants"][name]
    sections.append(f"""## A 17 N unknown push (thesis Figure 21)

The thesis shows one snapshot of a 17 N unknown push (its geometry is not given; Case 1's is
used). The arm holds: peak torque {fmt(m['peak_abs_torque'])} N m per joint (limits
{fmt(v['tau_lower'])} / {fmt(v['tau_upper'])}), largest angle error from the reachable posture
after onset {fmt(float(np.abs(v['q'][v['t'] >= 0.4] - reachable(v)).max()))} rad, solver
failures {m['solver_failures']}, fraction of time at a torque limit
{fmt(m['torque_limit_fraction'])}.

{figures("push17n", run_dir)}
""")

    # ---------------------------------------------------------------- the observer
    observer_rows = []
    for case, held_from, held_to in (("case1", 1.0, 4.4), ("case3", 0.6, 1.0),
                                     ("push17n", 1.0, 4.4)):
        _, case_variants, _ = data[case]
        reference_kind = "measured" if "measured" in case_variants else None
        estimated, unknown = case_variants["estimated"], case_variants["unknown"]
        held = (estimated["t"] >= held_from) & (estimated["t"] <= held_to)
        onset = float(unknown["disturbance_windows"][:, 0].min())
        row = [case, fmt(integral_sq_error(unknown, onset)),
               fmt(integral_sq_error(estimated, onset))]
        if reference_kind:
            measured = case_variants[reference_kind]
            row += [fmt(integral_sq_error(measured, onset)),
                    fmt(float(np.abs(unknown["q"][held] - measured["q"][held]).max())),
                    fmt(float(np.abs(estimated["q"][held] - measured["q"][held]).max()))]
        else:
            row += ["-", "-", "-"]
        observer_rows.append(row + [f"{held_from}-{held_to}"])
    sections.append(f"""## Beyond the thesis: sensing the unknown push

The thesis's controller sees an unknown push only through the state it has already moved, and,
with no integral action, leaves a steady offset for as long as the push lasts. The `estimated`
variants of `case1`, `case3` and `push17n` keep the push unknown to the model but add a
generalised-momentum disturbance observer (`controller.observer: {{gain: 20.0}}`, De Luca and
Mattone 2003): its estimate of the external joint torque enters the model as a generalised
force held over the window. The push is then countered as if it were measured:

{table(["case", "∫Σ(q - q_reach)² dt, unknown", "estimated", "measured",
        "max abs(q - q_measured), unknown (rad)", "estimated (rad)", "over (s)"],
       observer_rows)}

The last columns compare the angles while a push lasts, once its onset transient has passed
(Case 3: during the first push). push17n has no measured variant. After a push ends the
estimate decays at the same rate, so for about 3 / gain = 0.15 s the controller still counters
a push that is gone.
""")

    summary = table(["case", "thesis finding", "reproduced"],
                    [[case, finding, "yes" if holds else "no"] for case, finding, holds in checks])
    report = f"""# Reproduction of Sheth (2010), chapter 4

Generated by `python docs/make_reproduction.py` from the bundled scenarios (`limb-mpc run
<case>`); every number below is read from the runs' saved `timeseries.npz` and `metrics.json`.
The figures follow the thesis's layout (Figures 9-20). `tests/product/test_thesis_findings.py`
asserts each finding that holds and pins what the model does instead where one does not.

Two facts shape every case. The thesis's desired posture qd = 0 puts joint 2 above its upper
limit (-0.218 rad), so joint 2 stops at its limit and every run carries a 0.218 rad error there;
errors below are measured from the reachable posture (qd clipped to the limits) unless stated.
And the controller has no integral action: a push it does not model leaves a steady offset, and
the torque penalty W3 leaves joint 1 about 0.03 rad short of its target even undisturbed.

{summary}

{chr(10).join(sections)}"""
    (DOCS / "reproduction.md").write_text(report)
    print(f"wrote {DOCS / 'reproduction.md'}")
    for case, finding, holds in checks:
        print(f"  {case}: {finding}: {'holds' if holds else 'does not hold'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
