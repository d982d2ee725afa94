# A 3x3 variant (5 goal cells) for quick checks and tests.
name: gridworld
label: gridworld${.size}
size: 3
horizon: 8
episodes: 2
