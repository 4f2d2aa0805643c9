"""multion.sim"""
