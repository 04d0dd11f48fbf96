"""Task kinds: the glue between the platform (plan, store, runners) and the domain packages."""
