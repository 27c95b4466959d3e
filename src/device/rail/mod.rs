//! Rail controllers: the GRBL 1.1 protocol, and a manual rail moved by the operator.
