"""How a stage runs and is recorded: atomic writes, progress bars, the machine, provenance, the notebook
runner, and runs longer than a session in resumable pieces."""
