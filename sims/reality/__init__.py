"""pymunk models of the real systems: not differentiable, with the effects the simulators leave out."""
