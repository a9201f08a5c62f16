"""The synthetic multi-view driving world (numpy only): maps, traffic, the ego expert, scenarios,
the six-camera renderer, labels, QA pairs and the dataset on disk. See ``python -m model.world``."""
