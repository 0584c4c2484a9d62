"""From a depth frame to what the search fits: planes, the subject, points, and head/hand/foot detections."""
