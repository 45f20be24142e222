"""Pose graphs and what they come from: the model, file I/O, generators, the dataset
registry, outlier injection, the built instance, and the trajectory metrics."""
