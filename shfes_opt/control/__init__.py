"""Controller blocks, controller files and the parameter vector (Eqs. 21-26)."""
