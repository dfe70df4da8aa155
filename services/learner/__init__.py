"""learner service (see the issues that build it)."""
