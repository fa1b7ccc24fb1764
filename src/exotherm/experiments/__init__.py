"""Experiments: simulation, training, evaluation and sweeps over the environments."""
