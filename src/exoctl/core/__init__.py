"""The maths: models, gait, observers, admittance, controllers, modes. numpy only, no I/O."""
