name: procedural
root: null
