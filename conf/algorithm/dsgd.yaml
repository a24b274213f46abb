# Decentralised SGD: mix with the neighbours (Metropolis weights), then B steps. One persistent
# Adam, so its moments carry across rounds; optimizer=sgd primal_steps=1 is the textbook form.
defaults:
  - schema_dsgd
  - _self_
name: dsgd
reset_optimizer: false
