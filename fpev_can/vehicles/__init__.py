"""Vehicle profiles: the binding of the service's inputs and outputs to a car's DBC."""

from fpev_can.vehicles.profile import (
    DEFAULT_PROFILE,
    Binding,
    VehicleProfile,
    load_profile,
    profile_dbc,
)

__all__ = ["DEFAULT_PROFILE", "Binding", "VehicleProfile", "load_profile", "profile_dbc"]
