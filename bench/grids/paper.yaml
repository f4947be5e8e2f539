# The paper's grid: 3 models x 6 strategies x 5 sequences, 1 seed (uncle-bench sweep bench/grids/paper.yaml --dry-run).
# The real datasets need their roots: add config: {data: {datasets: {nyu_v2: {root: ...}, ...}}}.
preset: paper
models: [voiced, fusionnet, kbnet]
strategies: [finetune, ewc, lwf, replay, cmp, ancl]
sequences: [nyu_v2-scannet-void, nyu_v2-void-scannet, kitti-waymo-vkitti, kitti-vkitti-waymo, kitti-nyu_v2-waymo]
seeds: [0]
