# The thesis's limb reaching three hand targets in turn, the task the thesis's interface sets up
# with "Use Current Posture" (section 3): each target's posture is predicted by posture prediction
# (Marler et al. 2009; systems/body/posture.py, docs/posture.md) and becomes the controller's
# desired state at its start time. A push acts during the second reach. Not a thesis case: the thesis
# shows single reaches only (Figure 21).
description: |
  The 50th-percentile arm reaches three hand targets in turn (0, 2 and 4 s); a 10 N push up on the forearm acts during the second reach, 2.5-3.5 s.
  Each target's posture is predicted (Marler et al. 2009's joint displacement and discomfort); the figures mark each change of target.

# The arm: the thesis's 50th-percentile limb (Table 4), the built-in default.
arm: {}

initial_q: [1.39623, -0.6108, 0.26179]   # rad, thesis Table 5: the hand at (0.313, 0.617) m
initial_v: [0.0, 0.0, 0.0]               # rad/s
desired_v: [0.0, 0.0, 0.0]               # rad/s

desired:
  reaches:
    - start: 0.0
      target: [0.45, 0.30]    # m, forward and down from the start
    - start: 2.0
      target: [0.55, 0.05]    # m, far forward, near shoulder height
    - start: 4.0
      target: [0.30, 0.45]    # m, back up, near the body
  hand_point: [0.0, 0.0, 0.0] # the end of the hand link (Table 4's hand length)
  joint_displacement: 1.0     # Marler et al.'s objective sum, equal weights (docs/posture.md)
  discomfort: 1.0
  potential_energy: 0.0       # "not a significant factor" alone (Marler et al. 2009)
  tolerance: 1.0e-07          # m
  starts: 8
  seed: 0
  solver: snopt

controller:
  dt: 0.05                    # s, Table 5 "Time step"
  window_steps: 2             # Table 5 "Optimization window size" 0.1 s = 2 steps of dt
  w1: [3282.806]              # joint-angle error weight, Tables 7-8 row 1
  w2: [10.0]                  # joint-velocity error weight
  w3: [0.1]                   # torque weight
  torque_mode: constant       # one torque held over the whole window (thesis eq 3.5)
  solver: snopt
  initial_torque: [1.0]       # N m, Table 5 "Initial torque"
  known_force_sampling: mean
  tolerance: 1.0e-6
  max_iterations: 500
  residual_evaluator: auto
  infeasible_limits: relax
  observer: null             # no disturbance observer (the thesis's controller)
  quick_action: null         # the torque is held between updates (the thesis)
  sensing: null              # the controller sees the true state, at once

disturbances:
  - profile: constant
    magnitude: 10.0           # N
    frequency_hz: 0.0
    phase: 0.0
    direction_deg: 90.0       # straight up (+y)
    link: 2                   # the forearm
    distance: 0.12            # m from the elbow, about mid-forearm
    start: 2.5                # s, during the second reach
    end: 3.5                  # s
    kind: unknown

simulator:
  integration_scheme: runge_kutta3
  accuracy: 1.0e-6
  max_step_size: 0.01         # s
  use_error_control: true
  start_time: 0.0
  target_realtime_rate: 0.0
  publish_every_time_step: false

duration: 6.0                 # s
log_period: 0.01              # s
max_speed: 100.0              # rad/s

variants:
  - name: unknown
    overrides:
      disturbances[0].kind: unknown
  - name: known
    overrides:
      disturbances[0].kind: known
