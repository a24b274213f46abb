# Talk every round over every link. comm.every=2 / 4 are the paper's 50 % / 25 % frequencies;
# comm.drop_prob=0.25 takes each link down in a round with probability 0.25 (seeded, so both
# ends agree).
every: 1
drop_prob: 0.0
# Seconds to wait for a neighbour's message (or the others at a round's bookkeeping) before
# stopping with a message naming the agent that stalled.
timeout_s: 120.0
