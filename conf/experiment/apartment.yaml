# @package _global_
# RGB-D mapping of a generated apartment (the default), any Replica-layout folder, or robots' bags:
#   python -m ddnerf.train +experiment=apartment                     # a generated apartment
#   python -m ddnerf.train +experiment=apartment dataset=replica dataset.root=DIR dataset.gt_mesh=MESH
#   python -m ddnerf.train +experiment=apartment dataset=rosbag dataset.bags=[A,B,C] \
#       dataset.depth_topic=DEPTH dataset.pose_topic=POSE            # one bag per robot
# Nothing here is set per scene: the scene box comes from the depth maps, the round budget
# from the frame count (train.rounds=null: until every robot's last frame has arrived, then
# as many rounds again on every frame held), and each trajectory holds out its own frames
# (dataset.trajectories: one per robot, which every sequence reader takes: an apartment's
# robots, a Replica folder's parts, a rosbag team's bags). Every frame stays a keyframe and the truncation is
# 5 cm: benchmarks/mapping.py undoes each choice on the server over the apartment family.
defaults:
  - override /dataset: apartment
  - override /model: sdf
dataset:
  trajectories: ${agents}
model:
  hash_levels: 8
  hash_log2_table: 14
  hash_max_res: 256
  eval_samples: 128
  truncation: 0.05
train:
  mode: online
  frames_per_round: 5
  keyframe_every: 1
  rounds: null
  after_arrival: 1.0
  batch_rays: 1024
  log_every: 2
  checkpoint_every: 0
algorithm:
  primal_steps: 20
  lr: 0.01
  lr_final: 0.001
