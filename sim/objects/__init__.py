"""Object models: procedural, shipped with packages, or user meshes."""
