# The 17 N unknown push of the thesis's Figure 21 (Sheth 2010, section 4.2) restated as what the
# figure shows: a reach to a hand target, its posture predicted by posture prediction (Marler et
# al. 2009; systems/body/posture.py, docs/posture.md) rather than the thesis's qd = 0, whose joint 2
# is beyond its limit. The figure gives neither the target nor the push's point, direction or timing;
# the target here is forward at shoulder height, within comfortable reach of the 50th-percentile
# limb, and the push is Case 1's (Table 6) at 17 N, as in push17n.
description: |
  A reach to the hand target (0.60, 0.00) m while a 17 N unknown push acts up at the elbow, 0.4-4.5 s: the thesis's Figure 21 as a reach.
  The posture is predicted from the target (Marler et al. 2009); push17n is the same push with the thesis's qd = 0.

# The arm: the thesis's 50th-percentile limb (Table 4), the built-in default:
#   link length [0.29827, 0.247374, 0.1717] m, mass [2.8, 0.6, 0.1] kg,
#   joint limits lower [-0.401, -2.58, -0.9861], upper [2.155, -0.218, 1.2042] rad,
#   torque limits lower [-47, -58.7, -6], upper [66, 60.3, 12.2] N m.
arm: {}

# Table 5, "Input Parameters".
initial_q: [1.39623, -0.6108, 0.26179]   # rad, initial joint angle position
initial_v: [0.0, 0.0, 0.0]               # rad/s, initial joint angle velocity
desired_v: [0.0, 0.0, 0.0]               # rad/s, desired joint angle velocity
desired:
  target: [0.60, 0.00]        # m, forward at shoulder height
  joint_displacement: 1.0     # Marler et al.'s objective sum, equal weights (docs/posture.md)
  discomfort: 1.0
  potential_energy: 0.0
  tolerance: 1.0e-07          # m
  starts: 8
  seed: 0
  solver: snopt

controller:
  dt: 0.05                    # s, Table 5 "Time step"
  window_steps: 2             # Table 5 "Optimization window size" 0.1 s = 2 steps of dt
  w1: [3282.806]              # joint-angle error weight, Tables 7-8 row 1
  w2: [10.0]                  # joint-velocity error weight, Tables 7-8 row 1
  w3: [0.1]                   # torque weight, Tables 7-8 row 1
  torque_mode: constant       # one torque held over the whole window (thesis eq 3.5)
  solver: snopt
  initial_torque: [1.0]       # N m, Table 5 "Initial torque"
  known_force_sampling: mean  # a known force is previewed as its mean over each step
  tolerance: 1.0e-6
  max_iterations: 500
  residual_evaluator: auto   # compiled where a C compiler is found, else numpy
  infeasible_limits: relax   # when the angle limits cannot all be kept: solve without them
  observer: null             # no disturbance observer (the thesis's controller)
  quick_action: null         # the torque is held between updates (the thesis)
  sensing: null              # the controller sees the true state, at once

# Case 1's push (Table 6, column "Case 1") at Figure 21's 17 N.
disturbances:
  - profile: constant         # row 2 "Force type"
    magnitude: 17.0           # N, Figure 21 (Case 1: 4 N)
    frequency_hz: 0.0         # row 6 "Force freq": none
    phase: 0.0                # rad
    direction_deg: 90.0       # row 7 "Force direction": straight up (+y)
    link: 1                   # row 9 "Link"
    distance: 0.29827         # m, row 8 "Distance link": the end of link 1, the elbow
    start: 0.4                # s, row 3 "Disturbance start time"
    end: 4.5                  # s, row 4 "Disturbance end time"
    kind: unknown             # Figure 21: "17N unknown disturbance force"

# The thesis integrated with SUNDIALS IDA; here Drake's error-controlled Runge-Kutta 3.
simulator:
  integration_scheme: runge_kutta3
  accuracy: 1.0e-6
  max_step_size: 0.01         # s
  use_error_control: true
  start_time: 0.0
  target_realtime_rate: 0.0   # as fast as possible
  publish_every_time_step: false

duration: 5.0                 # s, every thesis case
log_period: 0.01              # s
max_speed: 100.0              # rad/s; a faster joint stops the run as diverged

variants:
  - name: unknown
    overrides:
      disturbances[0].kind: unknown
  - name: known
    overrides:
      disturbances[0].kind: known
