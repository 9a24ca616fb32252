"""Controllers written through ehakit's public plug-in interface, as a user would write them.

``leso`` is the linear extended state observer's math; ``adrc`` registers the LESO-based
ADRC (model-free and model-assisted) and ``oracle`` the full-state yardstick.
"""
