"""Many episodes and benches: the suite, the fault suite, the soak, the gait and budget benches."""
