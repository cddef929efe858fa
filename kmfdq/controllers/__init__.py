"""The controllers: the contract every controller fulfils, KMF-DQ and its baselines, and the registry."""
