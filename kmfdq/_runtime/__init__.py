"""Private runtime machinery: XLA flags, the persistent compile cache and stored programs."""
