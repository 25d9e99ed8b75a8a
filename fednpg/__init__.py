"""fednpg: the command line, the in-process simulator, run directories and plots."""
