# @package _global_
# HalfCheetahVel (target velocity U[0, 3]; reward -|v_x - v*| - 0.05 |a|^2; 200-step episodes), with the
# reference's cheetah-vel configuration: 100 training and 30 test tasks, 2000 initial steps per task,
# 400 prior + 600 posterior (RL only) steps on 5 tasks and 2000 updates per iteration, context batch 100,
# PEARL's protocol with 2 prior trajectories. The per-episode protocol uses variBAD's 2-episode trials.
env:
  name: cheetah_vel
  label: cheetah_vel
  horizon: 200
  episodes: 2
algo:
  total_frames: 1.0e6
