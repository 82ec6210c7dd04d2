"""The physics and depth core: arena geometry as arrays (``scene``), the depth camera
(``raycast``), the rigid body (``dynamics``), the cascaded flight controller (``control``),
collision checks (``collision``) and the batched physics step that runs them (``flight``).
Every jitted kernel here has a NumPy reference it is tested against."""
