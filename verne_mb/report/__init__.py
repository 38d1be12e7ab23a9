"""What a person reads.

Forward sampling against the geometric method (``compare``), the sums behind the figures (``analysis``), the
figures (``figures``), meshcat scenes saved as HTML (``viewer``), the cached stages of the report (``stages``)
and the report page (``page``).
"""
