"""Where everyone goes next: the int8 learned predictors, the classical ones, the planner's registry by name."""
