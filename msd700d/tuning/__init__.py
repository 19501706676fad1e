"""Tuning the filter's noise settings from recorded logs, without ground truth: the
tunable keys and their search space, the objective, the optimiser, the config edit.
Pure: the command (``commands.tune``) does the files, the processes and the clock."""
