"""The plant: a source-code FMI 2.0 Co-Simulation FMU of the cable robot, its build and its target."""
