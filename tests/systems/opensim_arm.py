"""The OpenSim side of tests/systems/test_opensim_stops.py, run as its own process: OpenSim's
wheel carries its own copy of CasADi's library, which, loaded into the test process, would stand
in for the casadi package's and break its import there.

Reads one JSON request on standard input, the arm and its elbow stop in our units (m, kg, kg m^2,
rad, N m/rad, N m s/rad) and what to compute: ``"moments"`` (a list of elbow stops, each with
its rows q1, q2, v1, v2: the limit force's moment at each) or ``"times"`` (the arm released
from ``q0``, ``v0`` under gravity alone, its angles at each time, OpenSim's Manager at
``accuracy``). Writes the answer as JSON.
"""

import json
import math
import sys

import opensim as osim


def build(arm: dict):
    """(model, coordinates, limit force): each body's frame at its proximal joint, its x axis
    along the link, the pin joints about z; the stop on the second coordinate in OpenSim's degree
    units (N m/deg, N m/(deg/s), deg)."""
    osim.Logger.setLevelString("error")
    model = osim.Model()
    model.setGravity(osim.Vec3(0.0, -9.81, 0.0))
    parent, offset, coordinates = model.getGround(), 0.0, []
    for i, (length, mass, izz) in enumerate(zip(arm["length"], arm["mass"], arm["inertia"])):
        body = osim.Body(f"link{i + 1}", mass, osim.Vec3(length / 2, 0.0, 0.0),
                         osim.Inertia(0.01 * izz, izz, izz))
        model.addBody(body)
        joint = osim.PinJoint(f"joint{i + 1}", parent, osim.Vec3(offset, 0.0, 0.0),
                              osim.Vec3(0.0), body, osim.Vec3(0.0), osim.Vec3(0.0))
        coordinate = joint.upd_coordinates(0)
        coordinate.setName(f"q{i + 1}")
        coordinate.setRangeMin(-10.0)
        coordinate.setRangeMax(10.0)
        model.addJoint(joint)
        coordinates.append(coordinate)
        parent, offset = body, length
    stop, per_degree = arm["stop"], math.pi / 180.0
    force = osim.CoordinateLimitForce()
    force.set_coordinate("q2")
    force.setUpperLimit(math.degrees(stop["upper"]))
    force.setLowerLimit(math.degrees(stop["lower"]))
    force.setUpperStiffness(stop["stiffness"] * per_degree)
    force.setLowerStiffness(stop["stiffness"] * per_degree)
    force.setDamping(stop["damping"] * per_degree)
    force.setTransition(math.degrees(stop["band"]))
    model.addForce(force)
    return model, coordinates, force


def moments(arm: dict, rows) -> list[float]:
    model, coordinates, force = build(arm)
    state = model.initSystem()
    answer = []
    for q1, q2, v1, v2 in rows:
        for coordinate, q, v in zip(coordinates, (q1, q2), (v1, v2)):
            coordinate.setValue(state, q, False)
            coordinate.setSpeedValue(state, v)
        model.realizeVelocity(state)
        answer.append(force.calcLimitForce(state))
    return answer


def released(arm: dict, q0, v0, times, accuracy: float) -> list[list[float]]:
    model, coordinates, _ = build(arm)
    state = model.initSystem()
    for coordinate, q, v in zip(coordinates, q0, v0):
        coordinate.setValue(state, q, False)
        coordinate.setSpeedValue(state, v)
    manager = osim.Manager(model)
    manager.setIntegratorAccuracy(accuracy)
    state.setTime(0.0)
    manager.initialize(state)
    angles = []
    for t in times:
        state = manager.integrate(t)
        angles.append([coordinate.getValue(state) for coordinate in coordinates])
    return angles


if __name__ == "__main__":
    request = json.load(sys.stdin)
    if "moments" in request:
        result = [moments({**request["arm"], "stop": each["stop"]}, each["rows"])
                  for each in request["moments"]]
    else:
        result = released(request["arm"], request["q0"], request["v0"], request["times"],
                          request["accuracy"])
    json.dump(result, sys.stdout)
