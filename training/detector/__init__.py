"""The group/person detector: rendered dataset, training targets, training, AP evaluation on frames and tracks."""
