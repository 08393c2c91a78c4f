"""tdcr: from no model to a learned closed-loop controller for a tendon-driven continuum robot."""

__version__ = "0.1.0"
