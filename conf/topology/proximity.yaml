# Moving robots: each agent follows its own camera trajectory (its training views in capture
# order, there and back every `period` rounds) and links with the agents within `radius`
# (scene units; the cameras of lego and of the procedural scene are about 4 units from the
# centre: with 3 agents on their spatial thirds, 5.5 links them about half the time).
defaults:
  - schema_proximity
  - _self_
name: proximity
radius: 5.5
period: 50
