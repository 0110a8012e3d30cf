"""Training: the typed config, the data, the paper's loss, the schedule, the loop and its hooks,
and data-parallel processes (``dicc train``)."""
