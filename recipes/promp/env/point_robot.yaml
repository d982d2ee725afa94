# @package _global_
# variBAD's sparse point robot: a 2-D point starts at (0, 0) and moves by 0.1 x clip(a, -1, 1); its goal lies
# on the unit semicircle (angle U[0, pi]); reward 1 - |s' - g| within 0.2 of the goal, else 0; trials of
# 3 episodes of 100 steps. Episode 1 is the pre-update data, episodes 2 and 3 run the adapted policy.
# Meta-batch: 40 tasks (the paper's meta_batch_size) x 1 trajectory each (the paper: 20 per task; one
# trial per task is variBAD's protocol, and what the evaluation adapts on): 8 000 frames per meta-iteration
# (episodes 1 and 2; episode 3 is not trained on).
env:
  name: point_robot
  label: point_robot_sparse
  variant: varibad
  reward: sparse
  horizon: 100
  episodes: 3
  task: {}
  xml_file: null
  threads: null
meta:
  tasks_per_batch: 40
  rollouts_per_task: 1
  total_frames: 3.0e6     # variBAD's docs/continuous.md budget (the paper runs ~1000 meta-iterations)
