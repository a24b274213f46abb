# Consensus ADMM (paper Algorithm 1).
name: cadmm
