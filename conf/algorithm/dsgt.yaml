# Decentralised gradient tracking: sends x - a*y and the tracker y (twice DSGD's bytes).
# One persistent Adam on the tracked direction; optimizer=sgd is the textbook form.
defaults:
  - schema_dsgt
  - _self_
name: dsgt
reset_optimizer: false
