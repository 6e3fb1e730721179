"""Rendering: the effect plan (what a scene calls for), its integrator with closed-form
visibility, the analytic first hit on a small convex polytope, and the render of every
mode in passes (`renderer`)."""
