"""Studies: the paper's figures (:mod:`~fpev_can.studies.paper`), design sweeps
(:mod:`~fpev_can.studies.sweep`) and the error metrics both report
(:mod:`~fpev_can.studies.metrics`)."""
