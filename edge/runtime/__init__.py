"""edge-run itself: the per-frame pipeline, its scheduler and assembly, the CLI, the run folder."""
