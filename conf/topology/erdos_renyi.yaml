name: erdos_renyi
p: 0.5
seed: 0
