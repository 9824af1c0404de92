"""caproto server parts shared by this project's servers (iocsim's machine, the daemon's ``TUNER:`` PVs)."""
