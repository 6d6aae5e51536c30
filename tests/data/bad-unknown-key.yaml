# A misspelled key is an error, never silently ignored.
format: 1
name: bad-unknown-key
points: {S: [0.0, 0.4, -0.9]}
start: S
cycle:
  - {hold_s: 1.0}
repeats: 3
