# Settings of a randomised-protocol set trained and measured, not shipped (README, "Range beams and
# proximity shaping"): every method and seed, Layout A randomised scenes, 1,000 episodes in one stage,
# range beams of five rays each and the proximity penalty from 6 m. The run records beside this file
# hold each run's budget, wall time, commit and quick evaluation. Trained with
#   sgnav train --method M --seed S --preset quick --config settings.yaml --out DIR
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_margin_m: 6.0
