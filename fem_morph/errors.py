"""The one base class of fem-morph's input errors."""


class InputError(ValueError):
    """Bad input to fem-morph — a value, a file, a mesh or a field that cannot give a right
    answer (λ ≤ 0, ν outside [−1, ½], a director undefined where it is evaluated, inverted
    triangles, an unreadable file, a scene key out of range). Every module's input error
    derives from it, so ``except InputError`` catches them all; it is a ValueError."""
