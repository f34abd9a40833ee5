# The shipped MAP policy on the second synthetic set: the small budget run eight times longer.
# bilinear-aod train --task aod-map --policy bilinear --budget small \
#   --config docs/results/shipped_v2/train.yaml --out runs/shipped_v2 --keep-best --threads 1
dqn:
  epsilon_decay_episodes: 4000
  per_beta_anneal_episodes: 8000
train:
  episodes: 8000
  eval_every: 250
  checkpoint_every: 250
