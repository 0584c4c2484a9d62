"""The depth likelihood: renderers of the body in candidate poses and the score of each against a frame."""
