# Lower bound: every agent alone on its own views, no communication.
name: independent
