"""ANTspin: locate UHF RFID tags with one spinning reader antenna.

The engine never imports a viewer; ``app/`` holds the command line and viewers.
"""

__version__ = "0.1.0"
