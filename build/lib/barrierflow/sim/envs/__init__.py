"""The scenes as gymnasium environments (one module a scene, one shared base)."""
