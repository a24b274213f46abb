"""Generated scenes: the procedural object, the room and the apartments."""
