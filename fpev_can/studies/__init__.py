"""Studies: the paper's figures (:mod:`~fpev_can.studies.paper`), design sweeps
(:mod:`~fpev_can.studies.sweep`), the error metrics both report
(:mod:`~fpev_can.studies.metrics`) and the receive-path fuzz campaign
(:mod:`~fpev_can.studies.fuzz_rx`)."""
