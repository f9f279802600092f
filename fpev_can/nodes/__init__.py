"""The two CAN nodes: the controller service and the simulated vehicle."""
