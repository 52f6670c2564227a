"""edge-run's start-up error, importable before NumPy loads (edge-run sets its thread policy first)."""


class StartupError(RuntimeError):
    """The pipeline cannot be built as asked (a missing or refused model file, a bad input, an unknown name)."""
