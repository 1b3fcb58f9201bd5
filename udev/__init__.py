"""udev rules for stable polecal device names (/dev/polecal/gx3, /dev/polecal/phins, /dev/polecal/adv).

A data package: it ships ``99-polecal.rules.template`` (see README.md beside it) so that
``polecal udev install`` finds the template in an installed polecal as in a checkout.
"""
