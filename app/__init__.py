"""The web demo and visual debugger: a viser server around the tracker."""
