# The flow mapping on line 7 is never closed; the parser notices at line 8.
format: 1
name: bad-invalid-yaml
points: {S: [0.0, 0.4, -0.9]}
start: S
cycle:
  - {hold_s: 1.0
  - {hold_s: 2.0}
