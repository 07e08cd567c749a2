"""The controller blocks of the paper's Fig. 3, one module each."""
