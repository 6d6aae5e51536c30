# A cycle needs at least one step.
format: 1
name: bad-empty-cycle
points: {S: [0.0, 0.4, -0.9]}
start: S
cycle: []
