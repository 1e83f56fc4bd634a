"""The synthetic face: a parametric 3D head rendered on the CPU, with exact 68-point labels."""
