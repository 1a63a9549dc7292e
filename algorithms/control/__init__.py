"""Control: PID and the box-following velocity controller."""
