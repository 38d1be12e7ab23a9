"""Every constraint of a solved pose.

It holds the constraint registry (``constraints``), the INA GLK 3 joint limit and joint readings
(``limits``), coal collision shapes (``collision``) and the checker that judges one pose or a batch
(``checker``).
"""
