"""Control: wheel-speed PI minor loop, slip ratio controller, output limits."""
