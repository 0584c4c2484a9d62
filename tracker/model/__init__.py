"""The body: kinematic chain, shape, meshes, skinning and canonical limb poses."""
