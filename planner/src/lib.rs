//! Planner: foothold selection and the whole-body convex step program (issue 4).
