"""Pure numerics: the plant model, kinematics, trajectories, the DHP / PD / MNN controllers and
the quality indices.  No I/O, no clock, no logging; deterministic given a seed."""
