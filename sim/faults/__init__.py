"""Seeded, composable fault injection for the lockstep episode and the wire tests (spec: the whole of it)."""
