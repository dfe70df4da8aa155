"""The live view (docs/view.md): a read-only client that draws the robots, the learner and the events in rerun."""
