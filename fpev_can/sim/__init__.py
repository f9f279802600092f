"""Simulation: the controller core against the simulated vehicle.

:mod:`~fpev_can.sim.closed_loop` runs plant, sensors and core directly (no bus);
:mod:`~fpev_can.sim.lockstep` runs both nodes in one process over python-can's virtual
bus, every value a DBC frame; :mod:`~fpev_can.sim.scenario` is the driver's demand over
time. No re-exports here: the vehicle node imports the scenario, and the lockstep loop
imports the nodes.
"""
