# As train.yaml, with mirror augmentation of the sampled transitions (the vision probe's).
# bilinear-aod train --task aod-map --policy bilinear --budget small --precision auto \
#   --config docs/results/shipped_v2/train_mirror.yaml --out runs/shipped_v2_mirror --keep-best
dqn:
  epsilon_decay_episodes: 4000
  per_beta_anneal_episodes: 8000
  mirror_augment: true
train:
  episodes: 8000
  eval_every: 250
  checkpoint_every: 250
