"""The survey stage: affine-KLT tracking seeded by the LiDAR prior and two-step bundle adjustment."""
