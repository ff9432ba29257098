"""RGB-D camera: ``camera`` (pinhole intrinsics, Azure Kinect presets, look_at, backproject),
``raycast`` (Open3D ray-cast renderer: ``SceneObject``, ``Renderer``, ``render_rgbd``,
``RGBDFrame``, ``Light``), ``textures`` (procedural wood/checker/stripe), ``noise`` (Azure-Kinect
style depth noise ``DepthNoise`` / ``apply_depth_noise``), ``depth_io`` (16-bit depth PNG)."""
