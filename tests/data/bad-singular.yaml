# The elbow is stretched (q3 = 0): the Jacobian is singular.
format: 1
name: bad-singular
points: {S: [0.0, 0.4, -0.9], T: [0.0, 0.4, 0.0]}
start: S
cycle:
  - {move_to: T, duration_s: 4.0}
  - {hold_s: 1.0}
