"""Obstacle avoidance under the formation controller, per robot, from its own sonar ring (pure math).

:mod:`rhlf.avoidance.ring`: the robot's body and its transducers, echoes as points in the robot frame.
:mod:`rhlf.avoidance.safety`: the safety layer (speed scaled by the time to collision, a stop at the stop
distance of the robot's deceleration, a deflection around what blocks the way; teammates' echoes left to the
formation) and the free width it reports for the group server's switch to a column (docs/control.md).
"""
