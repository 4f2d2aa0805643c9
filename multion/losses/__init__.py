"""multion.losses"""
