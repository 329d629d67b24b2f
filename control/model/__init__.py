"""The youBot's kinematic model (Pinocchio on the shipped URDF), the dimensions and level types
shared by tasks and solvers, and the activation functions."""
