# @package _global_
# Walker2D with random physics (body masses, inertias and friction scaled by 1.5^u, damping by 1.3^u, u ~ U[-3, 3]);
# 2 episodes of 200 steps per trial; an episode ends early when the walker falls, so a trial can be shorter
# than 400 steps (the VAE then learns from each batch row's first trial, masked to its own steps). The other
# settings start from cheetah-vel's (env/cheetah_vel.yaml) and take the reference implementation's walker
# configurations where they differ: variBAD decodes the next state (256-128, squared error) and no reward,
# a latent of 10, KL weight 1, action and reward embeddings of 32; PPO's clip 0.05, on the policy and the
# value loss (the average policy's: 0.1) and minibatches of 1 600 frames (4 of a 16 x 400 batch; RL²: 4
# of 32 x 400, the reference's 3 200).
defaults:
  - cheetah_vel
  - _self_
env:
  name: walker_rand_params
  label: walker_rand_params
loss:
  minibatches: 4
  clip_epsilon: "${for_agent:${agent},{average: 0.1},0.05}"
  clip_value: "${for_agent:${agent},{average: 0.1},0.05}"  # the reference clips the value loss at PPO's clip
vae:
  latent_dim: 10
  kl_weight: 1.0
  action_embedding: 32
  reward_embedding: 32
  decode_reward: false
  decode_state: true
  state_decoder_layers: [256, 128]
