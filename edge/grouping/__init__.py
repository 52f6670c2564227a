"""Who walks with whom: online trajectory-based group detection and group linking."""
