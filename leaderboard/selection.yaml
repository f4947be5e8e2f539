# The reference board's hyper-parameter selection (uncle-bench sweep leaderboard/selection.yaml).
# The regularisation strengths of EWC, LwF and ANCL over a small log grid that includes the
# paper's values (EWC 1, LwF 0.5, ANCL 1 / 0.5; ANCL's two terms keep the paper's 2:1 ratio),
# scored on a validation split held out of each twin's training data (eval.validation), seed 0,
# on one indoor and one outdoor sequence. One value per strategy is used on every sequence of the
# board: the one with the lowest validation error relative to each sequence's best, averaged over
# the two (the rows with sequence "A + B" of `uncle-bench report --db DB --table selection`;
# leaderboard/selection/selection.csv is that table). leaderboard/reference.yaml uses them.
preset: quick
models: [scaffold-unet]
strategies:
  - {name: ewc, grid: {lambda_ewc: [1, 100, 10000]}}
  - {name: lwf, grid: {lambda_lwf: [0.1, 0.5, 2.0]}}
  - {name: ancl, params: {lambda_ewc: 1, lambda_aux: 0.5}}
  - {name: ancl, params: {lambda_ewc: 10000, lambda_aux: 5000}}
sequences: [synthetic-nyu_v2-scannet-void, synthetic-kitti-waymo-vkitti]
seeds: [0]
set: [eval.validation=32]
num_threads: 1
workers: 2
