# Training settings of the shipped paper-protocol set (control_client/checkpoints/paper/):
#   sgnav train --all --preset quick --config training/ppo/data/paper-set.yaml --parallel 2 \
#       --out control_client/checkpoints/paper
# Every method and seed: Layout A paper scenes, 600 episodes, the preset's PPO settings, final checkpoint.
episodes: 600
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: paper
