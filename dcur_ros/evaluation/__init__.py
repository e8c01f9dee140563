"""Test episodes: the one routine, the per-epoch record, and where they run (inline or beside training)."""
