# fishnb synthetic aquarium, scene wBG, seed 3: an ultralytics pose dataset.
# Both cameras' images train; generate a second folder (another seed) for a held-out set.
path: ''  # empty: the folder of this file
train: [images/left, images/right]
val: [images/left, images/right]
kpt_shape: [5, 3]
flip_idx: [0, 1, 2, 3, 4]
# the loss's OKS sigmas (ultralytics' default 1/5 cannot pull a keypoint from the wrong end of a fish)
kpt_oks_sigmas: [0.5, 0.5, 0.5, 0.5, 0.5]
names:
  0: fish
kpt_names:
  0: [mouth, eye, dorsal_fin, ventral_fin, caudal_fin]
# fishnb extension: per-fish quality in labels/<side>/<pair>.quality (line by line), classes:
quality_names: [low, medium, high]
