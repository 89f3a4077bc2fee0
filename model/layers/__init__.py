"""StarNet's building blocks: track encoders, the star graph, the action decoder, the kinematic layer."""
