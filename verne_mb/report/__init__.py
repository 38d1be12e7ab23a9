"""What a person reads: forward sampling against the geometric method (``compare``),
meshcat scenes saved as HTML (``viewer``) and the report page (``page``).
"""
