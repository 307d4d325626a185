"""shfes-opt: modelling and MIMO control design of a magnetically levitated, shaftless energy-storage flywheel.

The plant is the 100 kWh SHFES of Li, Palazzolo et al., ASME J. Dyn. Sys. Meas. Control 140 (2018),
"Multi-Input-Multi-Output Control of a Utility-Scale, Shaftless Energy Storage Flywheel With a
Five-Degrees-of-Freedom Combination Magnetic Bearing". Units are SI inside; rpm only at the edges.
"""

__version__ = "0.1.0"
