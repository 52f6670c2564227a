"""The wire formats: the one frame definition and the codecs, the only modules that pack or unpack bytes."""
