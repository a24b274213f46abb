name: disk
radius: 0.6
seed: 1
