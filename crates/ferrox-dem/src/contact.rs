//! Linear spring-dashpot (Kelvin-Voigt) contact: normal and tangential springs and dashpots,
//! tangential spring integrated over the contact's life, Coulomb limit (thesis eqs.
//! 2.67-2.77, with the damping erratum of the digest).

use ferrox_core::{FerroxError, Result};

/// Parameters of one contact pair (particle-particle or particle-wall).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactModel {
    /// Normal spring stiffness k [N/m].
    pub k_normal: f64,
    /// Tangential spring stiffness [N/m] (the thesis uses the normal k).
    pub k_tangential: f64,
    /// Coefficient of restitution e in (0, 1] of a head-on collision.
    pub restitution: f64,
    /// Coulomb friction coefficient mu >= 0 (the thesis's dynamic mu_d).
    pub friction: f64,
    /// Tangential dashpot as a multiple of the normal one (the thesis uses 1).
    pub tangential_damping_ratio: f64,
    /// zeta = c / (2 sqrt(m* k)), derived from the restitution.
    pub zeta: f64,
}

/// Damping ratio of a linear spring-dashpot that returns restitution e:
/// e = exp(-pi zeta / sqrt(1 - zeta^2))  =>  zeta = a / sqrt(1 + a^2), a = -ln(e) / pi.
/// (The thesis prints sqrt(1 - a^2), eq. 2.81; that returns a different e.)
pub fn damping_ratio(restitution: f64) -> f64 {
    let a = -restitution.ln() / std::f64::consts::PI;
    a / (1.0 + a * a).sqrt()
}

impl ContactModel {
    pub fn new(k_normal: f64, k_tangential: f64, restitution: f64, friction: f64, tangential_damping_ratio: f64) -> Result<Self> {
        let pos = |name: &str, v: f64| -> Result<()> {
            if !(v.is_finite() && v > 0.0) {
                return Err(FerroxError::invalid(name, v, "a finite number > 0"));
            }
            Ok(())
        };
        pos("k", k_normal)?;
        pos("k_tangential", k_tangential)?;
        if !(restitution.is_finite() && restitution > 0.0 && restitution <= 1.0) {
            return Err(FerroxError::invalid("restitution", restitution, "a number in (0, 1]"));
        }
        if !(friction.is_finite() && friction >= 0.0) {
            return Err(FerroxError::invalid("friction", friction, "a finite number >= 0"));
        }
        if !(tangential_damping_ratio.is_finite() && tangential_damping_ratio >= 0.0) {
            return Err(FerroxError::invalid("tangential_damping_ratio", tangential_damping_ratio, "a finite number >= 0"));
        }
        Ok(ContactModel {
            k_normal,
            k_tangential,
            restitution,
            friction,
            tangential_damping_ratio,
            zeta: damping_ratio(restitution),
        })
    }

    /// Normal dashpot c = 2 zeta sqrt(m* k) for a pair of effective mass m*.
    #[inline]
    pub fn damping(&self, m_eff: f64) -> f64 {
        2.0 * self.zeta * (m_eff * self.k_normal).sqrt()
    }

    /// Duration of a head-on contact of a pair of effective mass m*:
    /// pi / (omega0 sqrt(1 - zeta^2)), omega0 = sqrt(k / m*).
    pub fn contact_time(&self, m_eff: f64) -> f64 {
        let w0 = (self.k_normal / m_eff).sqrt();
        std::f64::consts::PI / (w0 * (1.0 - self.zeta * self.zeta).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damping_ratio_returns_the_restitution() {
        for e in [0.1, 0.3, 0.6, 0.9, 0.999] {
            let z = damping_ratio(e);
            let back = (-std::f64::consts::PI * z / (1.0 - z * z).sqrt()).exp();
            assert!((back - e).abs() < 1e-14, "{e} {back}");
        }
        assert_eq!(damping_ratio(1.0), 0.0);
    }
}
