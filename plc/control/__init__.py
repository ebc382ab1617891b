"""Continuous control: kinematics, motion profiles, the Cartesian controller, motor commands.
Maths only: no I/O, no coordination."""
