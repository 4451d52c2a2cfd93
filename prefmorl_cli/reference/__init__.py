"""Reference players, not learners: the scripted planner and the exact discounted optimum (`horizon`)."""
