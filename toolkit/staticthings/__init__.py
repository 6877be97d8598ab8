"""StaticThings3D: FlyingThings3D-like static scenes (textured background box, many textured
objects) seen by a camera on a smooth trajectory, rendered with Embree (toolkit.render)."""
