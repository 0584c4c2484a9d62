"""Detections brought into the pose: unscented propagation, association, and per-joint confidence."""
