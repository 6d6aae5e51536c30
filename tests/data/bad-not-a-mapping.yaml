# A list at the top instead of a mapping of keys.
- format: 1
- name: bad-not-a-mapping
