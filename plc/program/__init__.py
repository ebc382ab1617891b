"""The PLC program frame: estimator, monitors, FSM and state specs, the common fault monitors."""
