"""refdop: the reference implementation of DOP (Riccio, Capobianco, Nardi, AAMAS 2018).

Read it next to the paper; PAPER_NOTES.md maps every equation and line of
Algorithm 1 to the function that implements it.
"""

__version__ = "0.1.0"
