# Settings of a randomised-protocol set being trained and measured, not shipped (README, "Range beams
# and proximity shaping"): every method and seed, Layout A randomised scenes, range beams of five rays
# each and the proximity penalty from 6 m, 1,000 episodes in the two stages the shipped sets use:
#   sgnav train --method M --seed S --preset quick --config settings.yaml --episodes 600 --out STAGE1
#   sgnav train --method M --seed S --preset quick --config settings.yaml --continue-from STAGE1 --out DIR
# (the second stage starts a new optimizer: the zips hold none). The run records beside this file
# hold each run's stages, budget, wall time, commit and quick evaluation.
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_margin_m: 6.0
