"""The world: pymunk physics of the field, robot and ball; action primitives; tasks."""
