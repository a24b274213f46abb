# Talk every round over every link. comm.every=2 / 4 are the paper's 50 % / 25 % frequencies;
# comm.drop_prob=0.25 takes each link down in a round with probability 0.25 (seeded, so both
# ends agree).
every: 1
drop_prob: 0.0
# Seconds to wait for a neighbour's message (or the others at a round's bookkeeping) before
# stopping with a message naming the agent that stalled.
timeout_s: 120.0
# Codec of every message: none | fp16 | bf16 | int8 | int4 | topk (topk sends topk_fraction of
# the values each round; int8 and int4 one float32 scale per int8_chunk values).
compress: none
topk_fraction: 0.1
int8_chunk: 1024
# int8 / int4 only: values in [-int_levels, int_levels] (null: all of 127 / 7); coarser, and
# mostly near 0, so that entropy=zstd shrinks them.
int_levels: null
# Emulate a slow link (0: off): each message takes 8 bytes / bandwidth + latency.
bandwidth_mbps: 0.0
latency_ms: 0.0
# Send while computing and use the neighbours' weights of the round before (cadmm, dsgd).
overlap: false
