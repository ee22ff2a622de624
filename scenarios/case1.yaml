# Thesis Case 1 (Sheth 2010, section 4.2, Figures 9-10): a constant, sustained 4 N push on the
# elbow while the arm moves from rest at q0 toward qd = 0; the three variants differ only in what
# the controller knows of the push (docs/formulation.md, "What each kind of disturbance gives
# the model").
description: |
  Case 1: constant 4 N push up at the elbow, 0.4-4.5 s; unknown vs measured vs known (thesis Table 6, Figures 9-10).
  Expected (thesis): the unknown push leaves larger joint-angle errors; the known one draws larger counter-torques, earlier.

# The arm: the thesis's 50th-percentile limb (Table 4), the built-in default:
#   link length [0.29827, 0.247374, 0.1717] m, mass [2.8, 0.6, 0.1] kg,
#   joint limits lower [-0.401, -2.58, -0.9861], upper [2.155, -0.218, 1.2042] rad,
#   torque limits lower [-47, -58.7, -6], upper [66, 60.3, 12.2] N m.
# joint_stops: null keeps the thesis's robot arm: its joint 2 is held at its upper limit
# (qd2 = 0 lies beyond it), where a stop would touch it and move the trajectories (by how much: docs/human.md,
# "Joint stops").
arm: {joint_stops: null}

# Table 5, "Input Parameters".
initial_q: [1.39623, -0.6108, 0.26179]   # rad, initial joint angle position
initial_v: [0.0, 0.0, 0.0]               # rad/s, initial joint angle velocity
desired_q: [0.0, 0.0, 0.0]               # rad; qd2 = 0 is above joint 2's upper limit -0.218
                                         # (Table 4): reported as a warning, kept as given
desired_v: [0.0, 0.0, 0.0]               # rad/s, desired joint angle velocity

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

# Table 6, column "Case 1".
disturbances:
  - profile: constant         # row 2 "Force type"
    magnitude: 4.0            # N, row 5 "Force magnitude"
    frequency_hz: 0.0         # row 6 "Force freq": none
    phase: 0.0                # rad
    direction_deg: 90.0       # row 7 "Force direction": straight up (+y)
    link: 1                   # row 9 "Link"
    distance: 0.29827         # m, row 8 "Distance link": the end of link 1, the elbow
    start: 0.4                # s, row 3 "Disturbance start time"
    end: 4.5                  # s, row 4 "Disturbance end time"
    kind: unknown             # row 1 "Disturbance type"; the variants change it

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

# Table 6 row 1: "Unknown, Known, Measured".
variants:
  - name: unknown
    overrides:
      disturbances[0].kind: unknown
  - name: measured
    overrides:
      disturbances[0].kind: measured
  - name: known
    overrides:
      disturbances[0].kind: known
  - name: estimated   # unknown to the model; a disturbance observer (gain 20/s) senses it
    overrides:
      disturbances[0].kind: unknown
      controller.observer: {gain: 20.0}
