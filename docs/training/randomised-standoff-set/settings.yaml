# Settings of a randomised-protocol set trained and measured, not shipped (README, "Range beams and
# proximity shaping"): every method and seed, Layout A randomised scenes, 1,000 episodes in one stage,
# range beams of five rays each and the proximity penalty measured to other candidates' stand-off
# regions (3 m margin). The run records beside this file hold each run's budget, wall time, commit and
# quick evaluation; the Oracle's three runs are those of ../randomised-standoff/ (the same settings).
# SGNav trained against the lite weights shipped at 313bfdd. Trained with
#   sgnav train --method M --seed S --preset quick --config settings.yaml --out DIR --resume
# sgnav-validation.jsonl and shipped-sgnav-validation.jsonl: benchmarks/bench_policy_validation.py
#   --method sgnav --checkpoint-dir DIR --seeds 0,1,2 --episodes 60 --protocol randomised --json FILE
# for this set and for control_client/checkpoints/randomised, at 304674b, with every episode's record.
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_to_standoff: true
