# variBAD's 5x5 gridworld (anchors): 4 episodes of 15 steps per trial, goal uniform over 21 cells.
name: gridworld
label: gridworld${.size}
size: 5
horizon: 15
episodes: 4
