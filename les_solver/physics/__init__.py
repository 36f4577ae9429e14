"""Physics terms of the LES: SGS, wall model, body forces (pressure gradient, fringe, turbines)."""
