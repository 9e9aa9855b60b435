"""armctl: the one command line for people.

It starts the stack, asks for IK/FK and analyses the workspace.
"""
