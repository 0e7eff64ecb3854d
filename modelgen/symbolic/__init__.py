"""The symbolic layer: the model API, the derivations from the Lagrangian, the built-in models."""
