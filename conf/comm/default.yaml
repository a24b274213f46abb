# Talk every round over every link. comm.every=2 / 4 are the paper's 50 % / 25 % frequencies;
# comm.drop_prob=0.25 takes each link down in a round with probability 0.25 (seeded, so both
# ends agree).
every: 1
drop_prob: 0.0
