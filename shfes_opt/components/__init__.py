"""Plant components: rotor, bearing eddy currents, housing FEM, amplifiers, sensors."""
