"""Traffic simulator (thesis appendix A): Dubins airplane, airport operations, random flights."""
