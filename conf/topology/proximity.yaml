# Moving robots: each agent follows its own camera trajectory (its training views in capture
# order, there and back every `period` rounds) and links with the agents within `radius`
# (scene units; lego's and the procedural scene's cameras are about 4 units from the centre).
name: proximity
radius: 3.0
period: 50
